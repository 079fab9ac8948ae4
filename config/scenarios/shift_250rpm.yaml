# Earlier shift point; the bench starts 50 rpm below it as in the default case.
name: shift_250rpm
description: "T_ps 17 N m, shift at 250 rpm (start 200 rpm), ramp road load"
operating_point:
  trigger_clutch1_rpm: 250.0
  initial_clutch1_rpm: 200.0
bounds:
  drop: [post_lockup_td_p2p_nm]   # the halved post-lock-up shuffle is asserted on the default case only
