# Low driver torque: T_ps 8 N m (x 15.4 first-gear ratio) barely exceeds the road load, so the
# bench starts at 295 rpm, just below the 300 rpm shift point (from the default 250 rpm clutch 1
# never reaches it: `simulate` then exits 1 with "clutch-1 speed peaked at ... rpm < 300 rpm").
name: tps_8_at_295rpm
description: "T_ps 8 N m from 295 rpm, shift at 300 rpm, ramp road load"
operating_point:
  t_ps_nm: 8.0
  initial_clutch1_rpm: 295.0
bounds:
  drop: [post_lockup_td_p2p_nm]   # the halved post-lock-up shuffle is asserted on the default case only
