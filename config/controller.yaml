# brdct-hil controller: NOMINAL model, observer, feedback law, limits and shift logic.
# SI units throughout; every name carries its unit. Sources: [P] Kim & Choi (the paper),
# [D] the bench's design defaults this project starts from, [C] chosen here (reason given).

sample_time_s: 0.001          # [D] 1 ms controller period
mu_nominal: 0.30              # [D] nominal clutch friction coefficient
law: proposed                 # proposed (eq. 32) | conventional (eq. 24-25, pinv) | none (no DOB term)

powertrain:                   # eq. 1-3, 42-43
  j_ps_kg_m2: 0.22            # [P] Table III
  j_eq2_kg_m2: 17.65          # [P] Table III, output side (eq. 2)
  j_v_kg_m2: 135.0            # [D] 1500 kg on 0.30 m wheels: 1500 * 0.30^2
  r1: 3.85                    # [P] Table III
  r2: 2.0                     # [P] Table III
  rf1: 4.0                    # [P] Table III
  rf2: 4.17                   # [P] Table III
  k_d_nm_rad: 10000.0         # [D] with J_v, J_eq2: 4.0 Hz shuffle mode
  c_d_nm_s_rad: 100.0         # [D] damping ratio about 0.13

ballramp:                     # eq. 4-19, one clutch; both clutches are the same hardware
  r_c_m: 0.11                 # [D]
  surfaces: 2                 # [P] eq. 18-19 factor 2
  r_b_m: 0.06                 # [D]
  ramp_angle_deg: 45.0        # [D] R_b tan(a) = 0.060 m > mu R_c = 0.033 m: self-energising, not self-locking
  r_a_m: 0.08                 # [D]
  r_s_m: 0.05                 # [C] return spring radius, same order as R_a
  lever_a_m: 0.030            # [D]
  lever_b_m: 0.020            # [D]
  lever_af_m: 0.005           # [D]
  lever_bf_m: 0.004           # [D]
  lever_a_slope_m_rad: 0.05   # [C] arm a grows 2.5 mm over the 0.05 rad stroke: L(theta) varies ~5 %
  mu_lever: 0.1               # [D]
  spring_preload_n: 50.0      # [C] return spring holds the plate open against the ramp
  spring_rate_n_rad: 500.0    # [C]
  spring_angle0_deg: 30.0     # [C] beta at theta = 0
  spring_angle_slope: 0.5     # [C] d beta / d theta
  touch_travel_m: 0.002       # [C] 2 mm air gap: touch point at theta = 0.0333 rad
  disk_k1_n_m: 2.0e+5         # [C] N(delta) = k1 delta + k2 delta^2: 225 N at 0.5 mm, 700 N at 1 mm
  disk_k2_n_m2: 5.0e+8        # [C]
  theta_max_rad: 0.15         # [C] ramp end stop (DBC angle range 0..0.16 rad)

observer:                     # disturbance estimator for D = [T_v, d]
  kind: kalman                # ehdob (paper eq. 48-55, kept as written) | kalman (disturbance states, below)
  kalman:                     # steady-state Kalman filter, brdct_hil/control/estimator.py; its poles follow
                              # from these densities (DARE), see the README "estimator" section
    # per-sample 1 sigma of the bench's speed estimates (config/plant.yaml realistic: M/T method,
    # sqrt(2) edge error x count / T (+) clock term): PMSM 16384 counts 0.030, clutch 8192 counts
    # 0.055, wheel 20000 counts 0.022 rad/s
    speed_noise_rad_s: [0.030, 0.055, 0.022]
    t_d_noise_nm: 0.31        # T40B 500 N m: 0.3 N m noise (+) 12-bit step 0.244/sqrt(12)
    t_v_jerk_psd: 4.0e+5      # load module (electro-hydraulic brake): its torque rate changes by
                              # ~200 N m/s within ~0.1 s -> jerk 2e3 N m/s^3 over 0.1 s: (2e3)^2 * 0.1
    d_model: random_walk      # f1 d: random walk (its Q never peaks above 1; with the density below no limit
                              # cycle down to the truth's inertias x 0.70) | integrated (a double integrator,
                              # t_c2_jerk_psd; its Q peaks at 1.5 near 20 Hz, a limit cycle from x 0.86 down),
                              # README design decision 10
    t_c2_rate_psd: 10.0       # random walk of the clutch-2 torque error f1 d, (N m)^2/s = the variance it gains
                              # per second. Chosen for the stability margin against a lighter bench (README
                              # design decision 10): of 10, 20, 40, 80 and 640, 10 is the one without a limit
                              # cycle at the truth's inertias x 0.70 (60-120 limit-cycle already at x 0.75).
                              # It is also what the d of the virtual bench gains: the ~7 N (f1 d ~3 N m)
                              # Dahl swing of the torque handover once per ~0.8 s IP, 3^2 / 0.8 = 11; the
                              # default run's true d: 10-12. (A full ~20 N reversal per IP would be 8^2/0.8 = 80.)
    t_c2_jerk_psd: 1.0e+6     # (d_model integrated) the reversal as a jerk: ~1e4 N m/s^3 over 10 ms
    model_psd: [0.16, 0.0144, 1.0, 1.0e-4]  # [slip, twist, T_d, w_v]: 10 % of each state's typical
                              # rate (40 rad/s^2, 12 rad/s^2, 100 N m/s, 1 rad/s^2) as white noise over
                              # a 10 ms correlation time (sigma^2 tau); biases go to the disturbances
    t_d_latency_samples: 1    # T40B output filter + transmission: the flange's value is 1 ms old
    input_latency_samples: 1  # T_ps flange and the load cell (amplifier filter): 1 ms old
    t_ps_error_rate_psd: 10.0 # random walk of a torque error on the PMSM shaft e_ps, (N m)^2/s (0: no such state).
                              # What it carries: the PMSM-side inertia error times w_ps' (the truth's J_ps is 8 %
                              # above this file's; the matrix and the robustness checks go to -30..+24 %), the
                              # T_ps flange's zero drift. In the IP w_ps' swings 0 -> -40 -> 0 rad/s^2 within
                              # ~0.4 s: 0.05 kg m^2 (a bench 24 % off) x 40 = 2 N m per 0.4 s, 2^2 / 0.4 = 10,
                              # the variance it gains per second (the rule of t_c2_rate_psd). Told from d by the
                              # output shaft (T_c2 acts on both shafts, e_ps on the PMSM's only); held while
                              # clutch 1 is locked (one shaft: not separable). README design decision 16.
  order_q: 3                  # [P] EH-DOB: "n and q are set to 3"
  poles_rad_s: [10.0, 50.0]   # [T_v, d]: all q+1 poles of a channel at -w. d: 50 rad/s [D].
                              # T_v: 10 rad/s [C] instead of 50: the road load changes slowly
                              # (brake ramps over 0.7 s; a ramp is tracked without error by the
                              # q = 3 internal model) and its estimate, built from the torque and
                              # speed sensors' increments, carries noise that grows with the pole
                              # (offline RMS T_v error 16.7 / 20.1 / 23.2 N m at 10 / 15 / 20 rad/s;
                              # settling ~0.7 s, done in first gear before the shift)

loopshaping:                  # Glover-McFarlane, eq. 44-46
  w1_gain: [8.0, 8.0]         # [C] W1 = diag(k (s+z)/s): integral action; slip bandwidth ~54 rad/s,
  w1_zero_rad_s: [20.0, 20.0] # [C]   T_d ~29 rad/s, gamma_min 2.05 (brdct-hil design prints them)
  output_scale: [1.0, 0.033333333] # [C] W2: slip in rad/s vs T_d in units of 30 Nm
  input_scale: [1.0, 1.0]     # [C] input scaling (absorbed into w1_gain)
  gamma_factor: 1.1           # [C] gamma = 1.1 gamma_min (usual choice)

limits:
  t_ps_min_nm: -50.0          # [C] PMSM may brake during the inertia phase
  t_ps_max_nm: 100.0          # [C]
  force_min_n: -200.0         # [C] actuator can pull the plate back
  force_max_n: 2000.0         # [C] within the DBC range (-2048..2047 N)
  d_hat_limit_n: 100.0        # [C] the law uses d_hat clamped to +-100 N (about 2x the largest
                              #     expected actuator error): a diverging estimate stays bounded

shift:                        # paper Sec. V
  t_ps_nm: 17.0               # [P] Fig. 11: 17 Nm
  trigger_clutch1_rpm: 300.0  # [P]
  tp_duration_s: 0.5          # [P] about 0.5 s torque phase
  ip_duration_s: 0.8          # [P] about 0.8 s inertia phase
  tp_capacity_margin: 0.3     # [C] off-going clutch keeps 30 % capacity margin (mu and kinematic
                              #     uncertainty of the locked clutch) while it hands over
  lockup_slip_rad_s: 0.3      # [C] lock-up once |slip| < 0.3 rad/s after the reference ends
  lockup_ramp_s: 0.1          # [C] clamp ramp of the on-coming clutch
  lockup_timeout_s: 0.2       # [C] force lock-up this long after the IP if slip has not closed
  clamp_force_n: 250.0        # [C] about 2x the torque capacity a 17 Nm source needs
  open_force_n: 0.0           # [C] retracted actuator
  mu_estimate_tau_s: 0.02     # [C] low-pass of the eq. 14 friction estimate
  tp_force_compensation: false # [C] paper: TP open loop. true adds -d_hat (matched column of
                              #     eq. 32) to the on-coming force in the TP; measured worse here
                              #     (the locked-clutch estimate lumps inertia error into d)
  ip_compensation_ramp_s: 0.03 # [C] the d column of beta(x) D_hat blended in linearly over the first
                              #     30 ms of the IP: the estimate is held across the clutch-1 release
                              #     and d re-converges (no single-pole decay: d_hat's error -1.2 N at the
                              #     IP start, -1.9 at 50 ms). The T_v column (a steady operating-point
                              #     term) is not ramped. Measured: slip RMS 0.111 -> 0.070 rad/s, T_d
                              #     2.77 -> 2.25 N m on the default case (0 = off). 50 ms was tried and
                              #     reverted (README design decision 13): T_d -12 % on the matrix, but
                              #     slip worse off it (T_ps 30 N m, a bench x 0.65 lighter worse than none)
  ps_flange_gap_tau_s: 0.1    # [C] the law compensates the PMSM-shaft error e_ps relative to what it
                              #     commanded, not to what the T_ps flange reads: e_ps_hat + low-pass of
                              #     (flange - previous command), time constant 0.1 s (~ the e_ps channel's
                              #     10 rad/s). The filter's T_ps input is the flange, so a flange zero error b
                              #     shows as e_ps_hat = -b; compensated as such it became b N m of real torque
                              #     (a review: T_d +11..51 % at b = +2..+4 N m). 0 = relative to the flange.

tare:                         # first-gear zero-point tare of clutch 2's load cell and angle encoder
  enabled: true               # [C] on (README design decision 17): d_hat otherwise carries the sensors' zero drifts
                              #     and the shift depends on their signs (+-2 N x +-1e-4 rad, seeds 1-3: T_d
                              #     1.77-2.88 N m, d error 3.2-24.7 % untared; 2.02-2.43, 3.1-3.5 % tared; mean T_d
                              #     2.24 -> 2.19, slip 0.087 -> 0.084). Its limit: an open actuator that rests at a
                              #     force other than open_force_n (a residual force that does not move) is taken for
                              #     a sensor error up to force_limit_n (2.9 N of residual with the +2 N drift: T_d
                              #     2.57 N m, d error 20 %). Not applied: a warning. false: no tare
  settle_s: 0.05              # [C] first-gear time before the mean starts (actuator force lag settled)
  min_samples: 20             # [C] fewer first-gear samples: no tare (reason in metrics.json sensor_tare)
  force_limit_n: 5.0          # [C] 2.5x the load cell's drift class (2 N): a larger mean is no drift, not applied
                              #     (+-5 N taken wrongly, e.g. a resting residual force: T_d <= 3.7 N m, the review)
  angle_limit_rad: 5.0e-4     # [C] 5x the encoder class's homing error (1e-4): not applied beyond. The bound on the
                              #     tare's own damage (a reading stuck there, the DBC-scaled angle taken for a zero
                              #     error): +-5e-4 rad costs slip <= 0.090, T_d <= 2.47; 1.9e-3 cost slip 0.29
  open_angle_rad: 0.0         # [C] the open ramp rests on its end stop (open_force_n below the spring preload)
  rest_force_n: 2.0           # [C] rest check: the load cell's least-squares trend over the window moves less
                              #     (an actuator still settling is not at rest; realistic noise: <= 0.21 N, x3 <= 0.45)
  rest_angle_rad: 1.0e-4      # [C] and the ramp angle's less than this (noise: <= 5e-6 rad, x3 <= 1.3e-5)
