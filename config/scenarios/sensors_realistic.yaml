# Sensors as a bench has them (encoder/pickup speeds, torque flange, load cell, angle encoder).
name: sensors_realistic
description: "default case with the realistic sensor set"
sensor_set: realistic
bounds:
  drop: [post_lockup_td_p2p_nm]   # the halved post-lock-up shuffle is asserted on the default case only
