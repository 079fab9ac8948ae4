# How `simulate` and `softhil` measure a shift (brdct_hil/metrics.py) and the bounds `--check`
# applies. Phases are measured on the plant truth (what the bench did). SI units.

converge_s: 0.1               # estimation errors over the IP after its first 0.1 s (observer convergence)
tp_release_fraction: 0.05     # TP ends when |T_c1| falls to 5 % of the torque clutch 1 carried at the shift request
ip_timeout_factor: 2.0        # diverged: clutch 2 not locked 2 x the planned IP (controller.yaml shift.ip_duration_s)
                              #   after the release
max_abs_slip_error_rad_s: 1.5 # diverged: |slip - slip_ref| anywhere in the IP above 1.5 rad/s (every case and law
                              #   of the scenario matrix peaks below 0.8 rad/s, the default run at 0.34; a 20 Hz
                              #   limit cycle of the d channel's former model reached 1.9-2.6 rad/s and was
                              #   "not diverged" under the 4 rad/s bound before)
max_abs_drive_torque_error_nm: 60.0 # diverged: |T_d - T_d_ref| in the IP above 60 N m (~40 % of the IP drive
                              #   torque; the default run peaks at 10 N m)
wheel_radius_m: 0.30          # J_v = 1500 kg x (0.30 m)^2 (controller.yaml); vehicle jerk in m/s^3 at this radius
jerk_filter_s: 0.01           # 10 ms moving mean of the vehicle acceleration before differentiating
post_lockup_window_s: 0.5     # drive-torque peak-to-peak over 0.5 s after clutch-2 lock-up (the 3-4 Hz shuffle)
lockup_slope_window_s: 0.01   # slip acceleration at lock-up: mean slope over the last 10 ms of slip

bounds:                       # `--check`: exit 1 when a bound is missed (a scenario file may change them)
  equal:
    shift_started: true
    locked_up: true
    diverged: false
  max:                        # the acceptance of the realistic-sensor matrix: twice better than the paper
    rms_slip_error_rad_s: 0.15      # paper Fig. 11: 0.33 rad/s
    rms_drive_torque_error_nm: 4.0  # paper Fig. 11: 8.00 N m
    rms_tv_error_nm: 8.0            # paper: 24.83 N m
    d_error_pct_of_peak: 5.0
    post_lockup_td_p2p_nm: 8.35     # half of the 16.7 N m the default run had before the IP end target tracked the load
  min:
    skill_tv: 0.5             # T_v estimate at least halves the error of a constant (ramp and step loads)
