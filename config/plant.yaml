# Virtual bench (sim_ecu) PLANT TRUTH. Deliberately not the controller's nominal model:
# the observer must estimate the difference. SI units; [N] = differs from the nominal set.

integration_step_s: 0.0001    # 0.1 ms fixed step; halving it changes metrics < 1 %
initial_clutch1_rpm: 250.0    # start in first gear below the 300 rpm shift point
duration_s: 2.6               # covers first gear, TP 0.5 s, IP 0.8 s, lock-up and second gear
heartbeat_timeout_s: 0.05     # bench safe state when the controller heartbeat stops this long

powertrain:
  j_ps_kg_m2: 0.2376          # [N] +8 % (PMSM rotor + coupling heavier than modelled)
  j_eq2_kg_m2: 16.59          # [N] -6 %
  j_v_kg_m2: 148.5            # [N] +10 % (vehicle 1650 kg)
  r1: 3.85
  r2: 2.0
  rf1: 4.0
  rf2: 4.17
  k_d_nm_rad: 10000.0
  c_d_nm_s_rad: 100.0

ballramp:                     # same hardware; the truth disk is 5 % stiffer, touch point 0.1 mm later
  r_c_m: 0.11
  surfaces: 2
  r_b_m: 0.06
  ramp_angle_deg: 45.0
  r_a_m: 0.08
  r_s_m: 0.05
  lever_a_m: 0.030
  lever_b_m: 0.020
  lever_af_m: 0.005
  lever_bf_m: 0.004
  lever_a_slope_m_rad: 0.05
  mu_lever: 0.1
  spring_preload_n: 50.0
  spring_rate_n_rad: 500.0
  spring_angle0_deg: 30.0
  spring_angle_slope: 0.5
  touch_travel_m: 0.0021      # [N]
  disk_k1_n_m: 2.1e+5         # [N]
  disk_k2_n_m2: 5.25e+8       # [N]
  theta_max_rad: 0.15

friction:                     # wet clutch: mu rises with slip speed, falls with temperature
  mu_base: 0.26
  mu_slip_gain: 0.08          # mu 0.26 at lock-up .. 0.33 at 14 rad/s slip (nominal 0.30)
  mu_slip_ref_rad_s: 10.0
  static_ratio: 1.1
  temp_coeff_per_k: -0.002
  temp_ref_c: 80.0

thermal:
  heat_capacity_j_k: 800.0
  thermal_resistance_k_w: 0.5
  initial_temp_c: 90.0
  ambient_c: 80.0

actuator:
  force_lag_s: 0.005          # 5 ms force loop
  command_delay_s: 0.001      # one sample transport delay
  sensor_friction_n: 12.0     # Coulomb friction between sensor and ramp
  sensor_friction_rel: 0.04   # plus 4 % of the force (seal/bearing friction)
  friction_presliding_ratio: 0.8  # Dahl model: right after a reversal 80 % of a force change is
                                  # absorbed by presliding friction (1 = pure stick)

pmsm:
  torque_lag_s: 0.002
  command_delay_s: 0.001

road:
  rolling_nm: 53.0            # 0.012 * 1650 kg * 9.81 * 0.30 m ... rounded for 1500 kg
  aero_nm_s2_rad2: 0.05
  brake_profile:              # electro-hydraulic load module [time_s, torque_nm]
    - [0.0, 60.0]
    - [0.9, 60.0]
    - [1.6, 140.0]
    - [10.0, 140.0]

sensors:
  seed: 1
  speed_noise_rad_s: 0.005
  torque_noise_nm: 0.05
  angle_noise_rad: 2.0e-6
  force_noise_n: 0.1
