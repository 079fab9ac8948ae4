# brdct-hil node config: the real bench. `brdct-hil run --config config/bench.yaml`
# Controller service on SocketCAN can0 at 1 Mbit/s, realtime 1 ms deadlines. The bench ECU is
# real hardware (no sim-ecu); the operator console plays the supervisor (SUPERVISOR_REQ:
# mode run, shift request, stop, reset). Bring the interface up first, e.g.
#   ip link set can0 type can bitrate 1000000 && ip link set up can0
# Paths are relative to this file's folder; out_dir is relative to the working directory.

bus:
  interface: socketcan
  channel: can0
  bitrate: 1000000            # must match the bus; the start-up bus-load check uses it
  receive_own_messages: false
  options: {}                 # e.g. {fd: false, ignore_rx_error_frames: false}
  receive_buffer_bytes: 4194304 # socket receive buffer (socketcan, udp_multicast): 4 MiB rides out a descheduled
                              # process; the kernel's drop count (queue overflow) is reported in rx_stats.json rx_queue
  kernel_filters: true        # socketcan: the kernel passes only the frames this node reads (python-can can_filters)

timing:
  mode: realtime
  busload_limit_percent: 60.0
  trigger: sensor_set         # realtime controller: a cycle when the sensor set is complete with new counters
                              # (lowest rx->tx latency) | deadline (a cycle per tick of its own 1 ms grid)
  fallback_s: 0.0005          # set not complete 1 period + 0.5 ms after the last set arrived (then every period): run on
                              # the deadline, last values held. (0.9 ms was tried: fewer fallbacks in one pair of runs, not
                              # in later ones; its fallback command then misses the bench's next tick, and a lost set after
                              # one merely 0.1 ms late gets no core step of its own -- README)
  arm_settle_s: 0.1           # realtime controller: the loop runs 0.1 s before the first arming (cold first cycles run late)

dbc: null                     # the shipped dbc/brdct_bench.dbc (the bench's contract)
controller: controller.yaml
plant: plant.yaml             # not used by `run` (sim-ecu only)
safety: safety.yaml           # safety-layer parameters (RX checks, TX gate, fault reactions)
law: null
out_dir: out/bench            # run log, rx_stats.json, ctrl_trace.csv

runlog:
  enabled: true
  format: blf
  decoded_csv: true
  name: runlog

timeouts:
  start_s: 30.0               # the bench must be publishing within 30 s
  lockstep_reply_s: 2.0
  idle_s: 1.0                 # bench frames silent 1 s: stop with an error (the rx checks already tripped)
  end_grace_s: 0.05

rx:
  timeout_factor: 3.0
  max_delta_counter: 2
  bad_counter_limit: 5

service:
  exit_on_stop: false         # on the bench a stop request is the safe state, not the end of the service
  max_duration_s: null        # until SIGINT/SIGTERM
  trace: true

ecu:                          # (sim-ecu only)
  supervisor: false

realtime:                     # process set-up at start (brdct_hil/nodes/realtime.py; README: realtime)
  enabled: true
  policy: fifo                # SCHED_FIFO: measured here p99 wake lateness 40 us vs 236 us under SCHED_OTHER
  priority: 80                # above the kernel's threaded IRQs (50), below the watchdogs (99)
  cpus: [1]                   # pin to one CPU (keep it free of other load: isolcpus or a cpuset on the bench PC)
  mlockall: true              # no page faults in the loop
  gc: freeze                  # start-up objects frozen, no automatic collection in the loop; safe points collect
  required: false             # true: a refused part (no CAP_SYS_NICE, no CPU 1) is an error, exit 2
  runaway_ms: 50.0            # a cycle (or a run without blocking) longer than this: SCHED_OTHER + DEADLINE_OVERRUN fault
  cpu_dma_latency_us: 0       # PM QoS (/dev/cpu_dma_latency, root): no CPU idle state with a wake-up latency while
                              # running (a cycle after an idle wait ran 2-3x slower here); system-wide, costs power
