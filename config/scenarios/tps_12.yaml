# Lower driver torque: clutch 1 takes about twice as long to reach the shift point (the source
# torque beyond the road load is roughly halved), so the run is longer; the brake ramp of the road
# load (0.9-1.6 s) is over before the inertia phase (about 1.6-2.3 s): T_v is constant there, so
# its skill against a constant is not meaningful and is not bounded here.
name: tps_12
description: "T_ps 12 N m, shift at 300 rpm, ramp road load"
operating_point:
  t_ps_nm: 12.0
  duration_s: 3.6
bounds:
  drop: [post_lockup_td_p2p_nm, skill_tv]   # the halved post-lock-up shuffle: default case only

