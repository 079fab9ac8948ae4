# brdct-hil node config: soft-HIL default (controller service + virtual bench ECU).
# One schema for both nodes: `brdct-hil run` reads bus/timing/dbc/controller/law/runlog/rx/
# timeouts/service, `brdct-hil sim-ecu` reads bus/timing/dbc/plant/runlog/rx/timeouts/ecu.
# `brdct-hil softhil` starts from this file and draws a bus channel of its own per run.
# Paths are relative to this file's folder; out_dir is relative to the working directory.

bus:                          # python-can: can.Bus(interface=, channel=, bitrate=, receive_own_messages=, **options)
  interface: virtual          # virtual | udp_multicast | socketcan | pcan | kvaser | vector | ... (any python-can interface)
  channel: brdct-softhil      # virtual: any name; udp_multicast: an IPv4 multicast group (e.g. 239.74.163.2), always on loopback only (127.0.0.1, TTL 0, own group); socketcan: vcan0/can0
  bitrate: 1000000            # bit/s; also the bus-load check at start-up (ignored by virtual/udp_multicast drivers)
  receive_own_messages: false
  options: {}                 # any further python-can keyword arguments, e.g. {port: 43113} for udp_multicast
  receive_buffer_bytes: 4194304 # socket receive buffer (socketcan, udp_multicast): 4 MiB rides out a descheduled
                              # process; the kernel's drop count (queue overflow) is reported in rx_stats.json rx_queue
  kernel_filters: true        # socketcan: the kernel passes only the frames this node reads (python-can can_filters)

timing:
  mode: lockstep              # lockstep (deterministic, as fast as the round trip allows) | realtime (1 ms deadlines)
  busload_limit_percent: 60.0 # refuse to start when the DBC's cyclic load exceeds this at bus.bitrate
  trigger: sensor_set         # realtime controller: a cycle when the sensor set is complete with new counters
                              # (lowest rx->tx latency) | deadline (a cycle per tick of its own 1 ms grid)
  fallback_s: 0.0005          # set not complete 1 period + 0.5 ms after the last set arrived (then every period): run on
                              # the deadline, last values held. (0.9 ms was tried: fewer fallbacks in one pair of runs, not
                              # in later ones; its fallback command then misses the bench's next tick, and a lost set after
                              # one merely 0.1 ms late gets no core step of its own -- README)
  arm_settle_s: 0.1           # realtime controller: the loop runs 0.1 s before the first arming (cold first cycles run late)

dbc: null                     # null = the shipped dbc/brdct_bench.dbc
controller: controller.yaml   # controller nominal config
plant: plant.yaml             # plant truth of the virtual bench ECU
safety: safety.yaml           # safety-layer parameters (RX checks, TX gate, fault reactions)
law: null                     # null = the controller config's law; proposed | conventional | none
out_dir: out/run              # output folder of `run` / `sim-ecu` (--out overrides)

runlog:
  enabled: true
  format: blf                 # blf (default) | asc | log (candump -L)
  decoded_csv: true           # <name>_decoded.csv: one row per frame, signals in SI
  name: runlog                # file stem

timeouts:
  start_s: 10.0               # wait this long for the other node (first frames / heartbeat), else exit 2
  lockstep_reply_s: 2.0       # lockstep: the bench waits this long for CTRL_CMD of cycle k, then its safe state
  idle_s: 2.0                 # controller: exit 2 when the bench has been silent this long
  end_grace_s: 0.05           # realtime bench: keep publishing this long after the stop request

rx:                           # E2E + freshness of this node's inputs (RxMonitor): the controller's sensor frames, the bench's CTRL_CMD
  timeout_factor: 10.0        # stale after 10 cycle times (10 ms for the sensor set, 100 ms for BENCH_STATUS).
                              # Lockstep judges freshness in simulated time (exact, any factor works). Realtime
                              # soft-HIL runs two Python nodes on a shared desktop OS, where a thread is now and
                              # then descheduled for several ms; bench.yaml keeps the tight 3 cycle times.
  max_delta_counter: 2        # one lost frame tolerated
  bad_counter_limit: 5        # leaky bad-frame window level that invalidates a message

service:                      # controller service
  exit_on_stop: true          # a supervisor stop request (after run) ends the service with exit 0
  max_duration_s: null        # null = until stopped (lockstep: simulated seconds)
  trace: true                 # ctrl_trace.csv: the controller's view per cycle

ecu:                          # virtual bench ECU
  supervisor: true            # also play the test supervisor: run + up-shift request, stop at the end
  shift_request_at_s: 0.0     # the shift itself starts when clutch 1 reaches 300 rpm (controller logic)
  duration_s: null            # null = plant.yaml duration_s
  safe_force_n: 0.0           # actuator force of the bench's own safe state (open)
  runlog: false               # the bench also writes ecu_<runlog.name>.* (the controller's log has every frame already)
  preload_t_ps_nm: 17.0       # operating point before the controller takes over: first gear, clutch 1 clamped;
  preload_force1_n: 250.0     #   equal to the controller's first-gear command (controller.yaml shift.t_ps_nm,
  preload_force2_n: 0.0       #   clamp_force_n, open_force_n); softhil sets them from the controller config

realtime:                     # process set-up at start of `run` / `sim-ecu` / realtime softhil (brdct_hil/nodes/realtime.py)
  enabled: true               # on: a realtime soft-HIL without it completed 0 of 5 shifts in one batch here (GC pauses
                              # and CFS stalls of 20-100 ms tripped the RX timeouts), 5 of 5 in another with 3-109
                              # overruns; with it as here 36 of 36, controller overruns 0 in 21, at most 8 (README: realtime).
                              # Lockstep applies only cpus (no deadlines; a lockstep pair runs flat out)
  policy: fifo                # fifo | rr | other. Without root / CAP_SYS_NICE: one warning line, SCHED_OTHER
  priority: 80                # 1..99 (fifo/rr)
  cpus: []                    # CPU affinity, e.g. [1]; [] = softhil pins the two processes, the controller on the
                              # last CPU and the bench on the one before (one CPU: left as is)
  mlockall: true              # lock current and future pages (without CAP_IPC_LOCK: one warning line)
  gc: freeze                  # normal | freeze | disable
  required: false             # true: a part that cannot be applied is an error (exit 2)
  runaway_ms: 50.0            # a cycle longer than this drops to SCHED_OTHER with a DEADLINE_OVERRUN fault
  cpu_dma_latency_us: 0       # hold /dev/cpu_dma_latency at 0 for the run (root; system-wide, ends with the process):
                              # idle CPUs poll instead of sleeping deep. Here it halved the controller's cycle work
                              # (p50 135-225 -> 82-109 us) and its overruns (0 in 4 -> 7 of 10 runs); null = leave
