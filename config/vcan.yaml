# brdct-hil node config: soft-HIL over real SocketCAN (vcan0), controller and bench ECU as two
# OS processes, lockstep. Used by the vcan test stage (tests/vcan/test_softhil_vcan.py):
#   brdct-hil sim-ecu --config config/vcan.yaml --out DIR &
#   brdct-hil run     --config config/vcan.yaml --out DIR
# Bring vcan0 up first (sudo modprobe vcan && sudo ip link add dev vcan0 type vcan &&
# sudo ip link set up vcan0), or run inside scripts/vcan-run (a VM where it exists).
# Lockstep, because in the TCG VM Python runs about 7x slower (and starts in tens of seconds to
# minutes: every file access goes through 9p): a realtime 1 kHz loop is not possible there, and
# lockstep makes the run exactly reproducible, so it scores like the in-process soft-HIL.
# Same plant, controller and scenario as config/softhil.yaml; only the bus and the time-outs
# (scaled for the slow VM) differ.
# Paths are relative to this file's folder; out_dir is relative to the working directory.

bus:
  interface: socketcan        # real Linux CAN stack (python-can socketcan), never 'virtual'
  channel: vcan0              # or can0 on hardware (then also timing.mode realtime, see bench.yaml)
  bitrate: 1000000            # vcan has no bitrate; used by the start-up bus-load check only
  receive_own_messages: false
  options: {}
  receive_buffer_bytes: 4194304 # 4 MiB socket receive buffer; a queue overflow is reported (rx_stats.json rx_queue)
  kernel_filters: false       # the vcan stage floods foreign IDs to test the nodes' own screening: let them through
                              # (bench.yaml: true, the kernel passes only the frames a node reads)

timing:
  mode: lockstep
  busload_limit_percent: 60.0

dbc: null
controller: controller.yaml
plant: plant.yaml
safety: safety.yaml           # safety-layer parameters (RX checks, TX gate, fault reactions)
law: null
out_dir: out/vcan

runlog:
  enabled: true
  format: log                 # candump -L text, so it compares line for line with `candump -L vcan0`
  decoded_csv: false          # saves a decode + CSV row per frame in the slow VM; `brdct-hil replay` decodes the log
  name: runlog

timeouts:                     # wall-clock limits, generous for the TCG VM (importing brdct_hil there
                              # takes 40-150 s, depending on the host's load)
  start_s: 300.0              # the other node must show up within this (its Python may still be importing)
  lockstep_reply_s: 10.0      # bench: no CTRL_CMD for cycle k within 10 s -> its safe state (a VM cycle takes ~13 ms)
  idle_s: 60.0                # controller: bench silent this long -> exit 2
  end_grace_s: 0.05

rx:
  timeout_factor: 10.0        # lockstep judges freshness in simulated time, as in softhil.yaml
  max_delta_counter: 2
  bad_counter_limit: 5

service:
  exit_on_stop: true          # the supervisor's stop at the end of the scenario ends `run` (exit 0)
  max_duration_s: null
  trace: true                 # ctrl_trace.csv: joined with ecu_truth.csv for the metrics

ecu:
  supervisor: true            # the ECU plays the test supervisor (run + up-shift, stop at the end);
                              # the cansend test turns this off and sends SUPERVISOR_REQ itself
  shift_request_at_s: 0.0
  duration_s: null            # plant.yaml duration_s (2.6 s)
  safe_force_n: 0.0
  runlog: false
  preload_t_ps_nm: 17.0       # = controller.yaml shift.t_ps_nm / clamp_force_n / open_force_n
  preload_force1_n: 250.0     #   (softhil sets these from the controller config; a separate
  preload_force2_n: 0.0       #   sim-ecu process reads them from here)
