# Robustness: the bench 20 % lighter than its own truth: J_ps, J_eq2 and J_v of config/plant.yaml x 0.8
# (against the controller's nominal model: J_ps -14 %, J_eq2 -25 %, J_v -12 %). With the d channel as an
# integrated random walk (observer.kalman.d_model: integrated) the proposed law limit-cycles at 20-22 Hz
# from about x 0.86 down (slip RMS 0.85 rad/s here, worse than `none`); README design decision 10.
name: inertia_minus_20
description: "plant inertias -20 % (robustness)"
mismatch:
  inertia_scale: 0.8
bounds:
  drop: [post_lockup_td_p2p_nm]   # the halved post-lock-up shuffle is asserted on the default case only
