# Every noise figure of the realistic set tripled. Acceptance: still locks up, and within the
# paper's figures (0.33 rad/s, 8.00 N m); the estimation bounds do not apply.
name: sensors_realistic_x3
description: "default case with the realistic sensor set, noise x 3"
sensor_set: realistic_x3
bounds:
  max:
    rms_slip_error_rad_s: 0.33
    rms_drive_torque_error_nm: 8.0
  drop: [rms_tv_error_nm, d_error_pct_of_peak, post_lockup_td_p2p_nm, skill_tv]
