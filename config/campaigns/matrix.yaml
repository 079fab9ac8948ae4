# The scenario matrix (config/scenarios/, one file per case) x the four laws, with the --check
# bounds each scenario applies (config/metrics.yaml and the scenario's own changes): the same
# verdicts as `brdct-hil simulate --scenario FILE --law LAW --check`, run in parallel.
# brdct-hil campaign config/campaigns/matrix.yaml --out out/matrix
name: matrix
base:                         # relative to this file: the configs next to it (a `config init` copy runs on its copies)
  controller: ../controller.yaml
  plant: ../plant.yaml
grid:
  scenario:
    - ../scenarios/default.yaml
    - ../scenarios/tps_12.yaml
    - ../scenarios/tps_25.yaml
    - ../scenarios/tps_8_at_295rpm.yaml
    - ../scenarios/shift_250rpm.yaml
    - ../scenarios/shift_400rpm.yaml
    - ../scenarios/load_constant.yaml
    - ../scenarios/load_step.yaml
    - ../scenarios/inertia_minus_10.yaml
    - ../scenarios/inertia_minus_20.yaml
    - ../scenarios/inertia_plus_15.yaml
    - ../scenarios/mu_steeper_20.yaml
    - ../scenarios/sensors_ideal.yaml
    - ../scenarios/sensors_realistic.yaml
    - ../scenarios/sensors_realistic_x3.yaml
laws: [proposed, conventional, none]
check_bounds: true
