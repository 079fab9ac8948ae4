# The bench 15 % heavier than its own truth: J_ps, J_eq2 and J_v of config/plant.yaml x 1.15.
name: inertia_plus_15
description: "plant inertias +15 %"
mismatch:
  inertia_scale: 1.15
bounds:
  drop: [post_lockup_td_p2p_nm]   # the halved post-lock-up shuffle is asserted on the default case only
