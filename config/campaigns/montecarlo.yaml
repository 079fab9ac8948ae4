# Monte-Carlo campaign: the default 1->2 up-shift over the plant truth's uncertainty.
# brdct-hil campaign config/campaigns/montecarlo.yaml --out out/montecarlo
# Every sample scales the plant truth (config/plant.yaml), never the controller's nominal model:
# the controller must cope with a plant it does not know.
name: montecarlo
base:                         # relative to this file: the configs next to it (a `config init` copy runs on its copies)
  controller: ../controller.yaml  # null = the shipped config/controller.yaml
  plant: ../plant.yaml            # null = the shipped config/plant.yaml
laws: [proposed]
montecarlo:
  n: 1000
  seed: 2026
  params:
    mu:                       # friction curve +-30 % (one factor on the whole mu(slip) curve)
      keys: [plant.friction.mu_base, plant.friction.mu_slip_gain]
      relative_pct: 30
    plant.powertrain.j_ps_kg_m2: {relative_pct: 20}   # inertias +-20 %
    plant.powertrain.j_eq2_kg_m2: {relative_pct: 20}
    plant.powertrain.j_v_kg_m2: {relative_pct: 20}
    plant.powertrain.k_d_nm_rad: {relative_pct: 20}   # drive-shaft stiffness +-20 %
    plant.sensors.seed: {integers: [1, 1000000]}      # sensor noise realisation
bounds:                       # the paper's figures (Fig. 11): slip 0.33 rad/s, drive torque 8.00 N m
  - diverged == false
  - rms_slip_error_rad_s <= 0.33
  - rms_drive_torque_error_nm <= 8.0
