# Constant road load (rolling + aero + a constant 60 N m brake): T_v barely moves in the IP, so
# its skill against a constant is not meaningful and is not bounded here.
name: load_constant
description: "T_ps 17 N m, shift at 300 rpm, constant road load"
load:
  brake_profile: [[0.0, 60.0], [10.0, 60.0]]
bounds:
  drop: [post_lockup_td_p2p_nm, skill_tv]
