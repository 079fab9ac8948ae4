# brdct-hil SAFETY LAYER (brdct_hil/safety: RX checks, TX gate, fault reactions). SI units; every name carries its unit.
# Read by brdct_hil.safety.config.load_safety; an unknown, missing or out-of-range key is one
# ConfigError naming this file and the dotted key, and nothing is half-applied.
# Numbers marked [N] come from the nominal soft-HIL up-shift (brdct_hil.simulate.run_offline with
# config/controller.yaml + config/plant.yaml), so that a healthy run never trips; see the comment.

rx:                               # receive stage: hold-last-value, supervisor, unknown IDs. E2E and freshness
                                  # (timeout_factor, max_delta_counter, bad_counter_limit) are the node config's rx
                                  # section: both nodes use them (softhil.yaml 10 cycle times, bench.yaml 3)
  hold_max_cycles: 3              # a message not usable (stale, bad window, implausible) is held at its last usable
                                  # values for at most 3 controller cycles, the 4th is a fault (HOLD_LIMIT + reason).
                                  # Silence of a 1 ms frame: fault <= 3 ms + 4 cycles + 1 cycle = 8 ms after its last frame
  supervisor_required: true       # armed needs a fresh SUPERVISOR_REQ: a stop request must be able to reach us
  unknown_id_limit: 15.0          # unknown-ID frames: +1 each, leaking 2000/s; level 15 = a babbling node. The leak is
  unknown_id_leak_per_s: 2000.0   # foreign traffic that still fits beside our 556 kbit/s on 1 Mbit/s (2000 frames of
                                  # 135 bits a second = 270 kbit/s), judged on the monotonic clock (realtime) or, in
                                  # lockstep, per cycle (2 frames a cycle) or per wall second, whichever clock ran longer
                                  # (a lockstep slower than real time, e.g. in a VM): such a flood (own frames on time) is counted
                                  # and reported, never a fault; a 5 kHz babble trips in ~11 ms; a stray frame never.
                                  # On SocketCAN the kernel filters foreign IDs out anyway (bus.kernel_filters).

plausibility:
  lock_detect_rad_s: 0.2          # |w_ps - w_ck| < 0.2 rad/s: clutch k locked (noise 0.005 rad/s, 1 ms skew < 0.1 rad/s [N])
  expect_locked_slip_rad_s: 0.5   # first gear (clutch 1) / second gear (clutch 2) while armed: slip may not exceed this
  expect_locked_after_s: 0.2      # ... from 0.2 s after arming or entering the phase (lets a re-armed clutch close)
  ratio_tol_rad_s: 0.5            # with a clutch locked: |w_c1 - r1 rf1 * w_c2 / (r2 rf2)| <= 0.5 + 2 % |w_c1|
  ratio_tol_rel: 0.02             #   (both input shafts ride the output shaft; ratios from controller.yaml powertrain)
  ratio_confirm_checks: 2         # ... found on 2 of the last 4 BENCH_STATUS checks (10 ms apart) before it is a verdict:
  ratio_confirm_window: 4         # near standstill the realistic encoders' M/T window holds one or two edges and a single
                                  # clutch-2 reading errs by up to 0.3 rad/s (x 1.85 in the ratio): one such sample tripped
                                  # a 60 s run at 1.3 rad/s (README, Safety); a broken or intermittent sensor does it again.
                                  # A single one: its values not used, counted (ratios_unconfirmed), a PLAUSIBILITY warning
  ratio_longterm_checks: 5        # ... or on 5 of the last 50 (0.5 s): a sensor wrong at every 4th check never fills the
  ratio_longterm_window: 50       # short window (realistic sensors near standstill: about 1 in 6000 checks)
  wheel_tol_rad_s: 3.0            # |w_c2/(r2 rf2) - w_v| <= 3 rad/s: drive-shaft twist rate (0.1 rad/s in the run [N])
  speed_skew_max_s: 0.0025        # BENCH_STATUS (10 ms, Clutch1Speed) is checked against a BENCH_SPEED at most 2.5 ms old
                                  # (or, without one, the next within 2.5 ms; unchecked: not used, counts as implausible)
  set_skew_max_frames: 1          # BENCH_SPEED/ACTUATOR/TORQUE are sent together (counters k mod 16): their latest
                                  # counters may drift at most 1 frame from the alignment first seen (a frame arriving
                                  # after the cycle boundary); more is a delayed or replayed frame -> implausible
  ranges:                         # physical ranges, each strictly inside the DBC range so that a value at a DBC limit
                                  # (sensor saturated, or an out_of_range injection) is implausible
    BENCH_SPEED.PsSpeed: [0.0, 600.0]           # DBC 0..655.35 rad/s
    BENCH_SPEED.Clutch2Speed: [0.0, 600.0]
    BENCH_SPEED.WheelSpeed: [-100.0, 400.0]     # DBC +-524 rad/s; the bench drives forward (1.7 rad/s in the run [N])
    BENCH_STATUS.Clutch1Speed: [0.0, 600.0]
    BENCH_ACTUATOR.Act1Angle: [-0.005, 0.153]   # end stops 0 - 5 mrad (an encoder's zero error) and theta_max
    BENCH_ACTUATOR.Act2Angle: [-0.005, 0.153]   #   0.15 rad + 3 mrad; DBC -0.01..0.15382
    BENCH_ACTUATOR.Act1Force: [-400.0, 2040.0]  # gate limits -200..2000 N plus sensor overshoot; DBC -2048..2047.5
    BENCH_ACTUATOR.Act2Force: [-400.0, 2040.0]
    BENCH_TORQUE.PsTorque: [-80.0, 130.0]       # gate limits -50..100 N m plus margin; DBC +-327.67
    BENCH_TORQUE.DriveTorque: [-800.0, 1580.0]  # first gear 15.4 x 100 N m at the gate limit; DBC +-1600
    BENCH_STATUS.Clutch1Temp: [233.15, 573.15]  # friction surface at most 300 degC; DBC max 642.65 K
    BENCH_STATUS.Clutch2Temp: [233.15, 573.15]
  gradients:                      # largest change between consecutive accepted frames (times the counter step);
                                  # >= 5x the largest change of the run [N] (noise included): a spike or noise burst
    BENCH_SPEED.PsSpeed: 1.0                    # 0.062 rad/s per ms [N] (1000 rad/s^2)
    BENCH_SPEED.Clutch2Speed: 1.0               # 0.059 [N]
    BENCH_SPEED.WheelSpeed: 0.5                 # 0.0007 [N], noise 0.005
    BENCH_STATUS.Clutch1Speed: 5.0              # per 10 ms frame: 1.08 [N]
    BENCH_ACTUATOR.Act1Angle: 0.05              # 0.011 rad (clutch 1 snaps open at the IP start) [N]
    BENCH_ACTUATOR.Act2Angle: 0.05
    BENCH_ACTUATOR.Act1Force: 150.0             # 29 N (5 ms force lag after the 160 N command step) [N]
    BENCH_ACTUATOR.Act2Force: 150.0
    BENCH_TORQUE.PsTorque: 10.0                 # 0.99 N m [N]; a 5 N m gate step through the 2 ms lag is < 2.5
    BENCH_TORQUE.DriveTorque: 20.0              # 1.14 N m [N]

stuck:                            # value bit-identical for `frames` accepted frames while the E2E counter moves
  enabled: true
  signals:
    # Speeds and torques: noise >= 0.5 DBC step, so two readings of a live sensor agree with a
    # probability below ~0.5 and N = 50 identical ones below 1e-15 (N = 20 was seen to fire on
    # Clutch1Speed sent at 1 kHz while the bench holds its INIT point: 0.68^19 = 6e-4). Angles (noise 0.1 step) and forces (0.2 step) legitimately repeat while
    # their true value is constant, so they count only while something that must move them moved
    # (`excite`): a force its command, an angle its force. Exempt bands: end stops / saturation,
    # and for speeds |w| < exempt_within (0.5 rad/s, ~5 rpm): near standstill an encoder's M/T speed
    # changes by less than one DBC step between its few edges (edge error 0.05 counts: ~7 % of w),
    # so a live reading repeats for 50 frames (a 60 s realtime run braking to standstill tripped on
    # "WheelSpeed stuck at 0.002" and "Clutch2Speed stuck at 0.05"); a stuck speed sensor there is
    # still caught by the speed-ratio checks, and no shift runs at 5 rpm.
    BENCH_SPEED.PsSpeed: {frames: 50, excite: "", min_change: 0.0, exempt_below: 0.0, exempt_above: 655.35, exempt_within: 0.5}
    BENCH_SPEED.Clutch2Speed: {frames: 50, excite: "", min_change: 0.0, exempt_below: 0.0, exempt_above: 655.35, exempt_within: 0.5}
    BENCH_SPEED.WheelSpeed: {frames: 50, excite: "", min_change: 0.0, exempt_below: -524.288, exempt_above: 524.287, exempt_within: 0.5}
    BENCH_STATUS.Clutch1Speed: {frames: 50, excite: "", min_change: 0.0, exempt_below: 0.0, exempt_above: 655.35, exempt_within: 0.5}
    BENCH_TORQUE.PsTorque: {frames: 50, excite: "", min_change: 0.0, exempt_below: -327.68, exempt_above: 327.67}
    BENCH_TORQUE.DriveTorque: {frames: 50, excite: "", min_change: 0.0, exempt_below: -1600.0, exempt_above: 1600.0}
    BENCH_ACTUATOR.Act1Force: {frames: 50, excite: Act1ForceCmd, min_change: 10.0, exempt_below: -2048.0, exempt_above: 2047.5}
    BENCH_ACTUATOR.Act2Force: {frames: 50, excite: Act2ForceCmd, min_change: 10.0, exempt_below: -2048.0, exempt_above: 2047.5}
    BENCH_ACTUATOR.Act1Angle: {frames: 50, excite: BENCH_ACTUATOR.Act1Force, min_change: 10.0, exempt_below: 0.0005, exempt_above: 0.1495}
    BENCH_ACTUATOR.Act2Angle: {frames: 50, excite: BENCH_ACTUATOR.Act2Force, min_change: 10.0, exempt_below: 0.0005, exempt_above: 0.1495}

tx:                               # TX gate before every send
  allowed_frames: [CTRL_CMD, CTRL_STATUS]
  t_ps_min_nm: -50.0              # = controller.yaml limits: a healthy law never reaches the gate's clamp
  t_ps_max_nm: 100.0
  force_min_n: -200.0
  force_max_n: 2000.0
  t_ps_rate_nm_s: 5000.0          # 5 N m per 1 ms cycle; largest step of the run 2.5 N m (inertia-phase feedback) [N]
  force_rate_n_s: 200000.0        # 200 N per cycle; largest step 160 N (clamp force -> torque-phase capacity) [N]
  rate_max_gap_cycles: 2          # after a late (overrun) cycle at most two steps at once
  tie_up:                         # capacities from commanded forces: inverse of BallRamp.force_for_torque at mu
    mu: 0.30                      # nominal (controller.yaml mu_nominal): the same kinematics the law inverts
    single_capacity_nm: 5.0       # outside the torque phase the weaker clutch holds at most 5 N m (0 in the run [N])
    tp_gain: 2.0                  # torque phase: cap1 + cap2 <= 2 |T_ps| + 10 N m (34 N m = 2.0 x 17 at the TP start [N])
    tp_margin_nm: 10.0

safe_state:
  safe_force_n: 0.0               # open (retracted) actuator = controller.yaml shift.open_force_n = ecu.safe_force_n
  torque_ramp_nm_s: 1000.0        # PMSM torque to zero first: 17 N m in 17 ms
  force_ramp_n_s: 25000.0         # then the actuators: 250 N clamp force in 10 ms
  arm_fresh_s: 0.0                # initial arm as soon as run is requested and every input is usable
  rearm_fresh_s: 0.2              # a reset is honoured only after 0.2 s of fresh, plausible inputs

bus:                              # SocketCAN error frames and send failures
  send_retries: 2                 # immediate retries of ENOBUFS / "Transmit buffer full" (then the frame is dropped)
  send_fail_limit: 3              # 3 consecutive failed sends: comms fault (BUS_ERROR)
  error_frame_limit: 20.0         # error frames: +1 each, leaking 10/s; level 20 is a fault (BUS_ERROR)
  error_frame_leak_per_s: 10.0
  fault_on_error_passive: true    # error passive: our frames may no longer reach the bench reliably
