# Friction coefficient rising 20 % faster with slip: mu_slip_gain of the truth 0.08 -> 0.096
# (mu 0.26 at lock-up .. about 0.345 at 14 rad/s of slip instead of 0.33).
name: mu_steeper_20
description: "mu(slip) curve 20 % steeper"
mismatch:
  mu_slip_gain_scale: 1.2
bounds:
  drop: [post_lockup_td_p2p_nm]   # the halved post-lock-up shuffle is asserted on the default case only
