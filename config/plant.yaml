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
  set: realistic              # realistic | ideal | realistic_x3 (realistic with every noise figure x3)
  seed: 1
  # -- ideal: Gaussian noise only (the first model of this bench; optimistic, kept by name) --
  speed_noise_rad_s: 0.005
  torque_noise_nm: 0.05
  angle_noise_rad: 2.0e-6
  force_noise_n: 0.1
  # -- realistic: one hardware class per sensor; the bench ECU computes speeds at its 1 kHz cycle --
  # Bench ECU: MCU with quadrature-encoder/capture units whose edge time stamps run at 1 MHz
  # (1 us) and a 12-bit SAR ADC on +-10 V front ends (STM32/TI C2000 class); crystal +-50 ppm.
  # Every value here is at least as coarse as the DBC scaling (tests/test_sensors.py checks it).
  realistic:
    ps_speed:                 # PMSM shaft: TTL incremental encoder, 4096 lines x4 quadrature
      counts_per_rev: 16384   # (Kuebler Sendix 5020 / Heidenhain ERN 1000 class)
      edge_error_counts: 0.05 # graduation + quadrature phase error: "position error within one signal
                              # period" +-1..2 % of the line period = 4..8 % of a count; 1 sigma 5 %
      method: period          # M/T: counts between the last edges of two cycles / time between them
      timer_clock_hz: 1.0e+6  # 1 us capture: resolution w/(f_clk T) = 0.031 rad/s at 300 rpm
      scale_error_ppm: 50.0   # ECU crystal tolerance
      latency_samples: 0      # computed at the cycle (the M/T window itself lags ~T/2)
    clutch_speed:             # input shafts 1 and 2: hollow-shaft TTL encoder, 2048 lines x4
      counts_per_rev: 8192    # (Kuebler Sendix 5820 hollow-shaft class; a shaft in a gearbox
      edge_error_counts: 0.05 #  takes no finer disk); edge error as for the PMSM encoder
      method: period
      timer_clock_hz: 1.0e+6
      scale_error_ppm: 50.0
      latency_samples: 0
    wheel_speed:              # vehicle-module flywheel: 5000 lines x4 (Heidenhain ROD 426 class)
      counts_per_rev: 20000
      edge_error_counts: 0.05
      method: period
      timer_clock_hz: 1.0e+6  # 2e-3 rad/s resolution at the 2 rad/s wheel speed of the shift
      scale_error_ppm: 50.0
      latency_samples: 0
    ps_torque:                # PMSM torque flange, HBM T40B 50 N m (accuracy class 0.1), voltage output
      resolution: 0.0244      # 12-bit ADC over +-10 V = +-M_nom (2 x 50 N m / 4096), 1 N m-scale
      noise: 0.03             # residual ripple ~40 mV p-p of 10 V: 0.067 % of M_nom 1 sigma
      bias: 0.05              # zero-signal temperature effect 0.1 % of M_nom per 10 K (voltage output)
      latency_samples: 1      # 1 kHz output filter group delay + digital transmission ~1 ms
    drive_torque:             # drive-shaft torque flange, HBM T40B 500 N m (accuracy class 0.05)
      resolution: 0.244       # 12-bit ADC over +-10 V = +-500 N m
      noise: 0.3              # residual ripple as above: 0.06 % of M_nom 1 sigma
      bias: 0.25              # zero-signal temperature effect 0.05 % of M_nom per 10 K
      latency_samples: 1      # as the PMSM flange
    actuator_force:           # actuator load cell 2 kN (HBM U9C class) + strain-gauge amplifier
      resolution: 0.977       # 12-bit ADC over +-10 V = +-2 kN
      noise: 0.5              # amplifier noise at the 1 kHz Bessel filter, 0.025 % of 2 kN, 1 sigma
      bias: 2.0               # zero-point temperature effect 0.1 % of 2 kN per 10 K
      latency_samples: 1      # amplifier filter group delay ~1 ms
    actuator_angle:           # ramp angle: 18-bit absolute encoder (RLS AksIM-2 / Renishaw class)
      resolution: 2.397e-5    # 2 pi / 2^18 rad
      noise: 1.0e-5           # position noise ~0.4 LSB rms
      bias: 1.0e-4            # zero (homing) reference error, 0.006 deg
      latency_samples: 0      # BiSS/SSI read at the cycle start
