# Later shift point: more slip to synchronise in the same 0.8 s IP; the bench starts 50 rpm below it.
name: shift_400rpm
description: "T_ps 17 N m, shift at 400 rpm (start 350 rpm), ramp road load"
operating_point:
  trigger_clutch1_rpm: 400.0
  initial_clutch1_rpm: 350.0
bounds:
  drop: [post_lockup_td_p2p_nm]   # the halved post-lock-up shuffle is asserted on the default case only
