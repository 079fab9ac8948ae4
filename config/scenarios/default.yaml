# The default case of the matrix: T_ps 17 N m, shift at 300 rpm, today's ramp road load, the plant
# config's own sensors, the plant truth of config/plant.yaml. Nothing is changed: running it equals
# `brdct-hil simulate` without --scenario. The bounds are those of config/metrics.yaml.
name: default
description: "T_ps 17 N m, shift at 300 rpm, ramp road load (paper Sec. V, Fig. 11)"
