# Higher driver torque: the shift point comes sooner and clutch 2 carries more torque in the IP.
name: tps_25
description: "T_ps 25 N m, shift at 300 rpm, ramp road load"
operating_point:
  t_ps_nm: 25.0
bounds:
  drop: [post_lockup_td_p2p_nm]   # the halved post-lock-up shuffle is asserted on the default case only
