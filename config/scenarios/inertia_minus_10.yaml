# The bench 10 % lighter than its own truth: J_ps, J_eq2 and J_v of config/plant.yaml x 0.9
# (the controller's nominal model is unchanged).
name: inertia_minus_10
description: "plant inertias -10 %"
mismatch:
  inertia_scale: 0.9
bounds:
  drop: [post_lockup_td_p2p_nm]   # the halved post-lock-up shuffle is asserted on the default case only
