# The near-ideal sensor noise the project started with (speeds 0.005 rad/s, torques 0.05 N m).
name: sensors_ideal
description: "default case with the ideal sensor set"
sensor_set: ideal
bounds:
  drop: [post_lockup_td_p2p_nm]   # the halved post-lock-up shuffle is asserted on the default case only
