# A 40 N m step of the brake load inside the inertia phase: the default IP runs from about 1.0 s
# to 1.8 s, the step comes at 1.3 s (over 1 ms).
name: load_step
description: "T_ps 17 N m, shift at 300 rpm, road load step of 40 N m at 1.3 s (inside the IP)"
load:
  brake_profile: [[0.0, 60.0], [1.3, 60.0], [1.301, 100.0], [10.0, 100.0]]
bounds:
  drop: [post_lockup_td_p2p_nm]   # the halved post-lock-up shuffle is asserted on the default case only
