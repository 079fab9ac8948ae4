"""Service-loop benchmark, printed as JSON.

    python benchmarks/loop.py [--out DIR] [--no-udp]

* ``cycle_us``: one controller cycle without the bus: decode of one sensor set (BENCH_SPEED,
  BENCH_ACTUATOR, BENCH_TORQUE, plus BENCH_STATUS every 10th cycle) with E2E checks and the
  RxMonitor, the Measurement, ``ShiftController.step``, encode of CTRL_CMD (p50/p99/max over
  the 2600 cycles of the default shift, frames recorded from a soft-HIL run).
* ``service_cycle_us``: the same inside :class:`brdct_hil.service.ControllerService` on the
  virtual bus, from the first frame of the set to CTRL_CMD sent, run log (BLF + decoded CSV)
  and ctrl_trace.csv included.
* ``lockstep``: simulated seconds per wall second of the full soft-HIL shift: one process on
  the virtual bus (the cooperative loop only), and two processes on udp_multicast (whole run,
  process start-up included).
* ``realtime``: a full shift at 1 kHz on the virtual bus (bench thread + controller thread):
  period jitter ``|actual period - 1 ms|`` p50/p99/max, wake-up lateness, overruns and
  skipped deadlines per node, and whether the shift completed.
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from brdct_hil.bus import contract  # noqa: E402
from brdct_hil.bus.codec import BusCodec  # noqa: E402
from brdct_hil.bus.e2e import counter_of  # noqa: E402
from brdct_hil.bus.freshness import RxMonitor  # noqa: E402
from brdct_hil.bus.runlog import read_frames  # noqa: E402
from brdct_hil.bus.timing import percentiles  # noqa: E402


def _us(samples: list[float]) -> dict[str, float | None]:
    return {k: (None if v is None else round(v * 1e6, 2)) for k, v in percentiles(samples).items()}


def bench_cycle(log: Path) -> dict[str, object]:
    """Decode + monitor + step + encode per sensor set, replayed from a recorded run log."""
    from brdct_hil.control.controller import Measurement, ShiftController
    from brdct_hil.params import load_controller

    codec = BusCodec.default()
    cfg = load_controller()
    frames = [(m.arbitration_id, bytes(m.data)) for m in read_frames(log) if m.is_rx]
    ctrl = ShiftController(cfg)
    ctrl.request_shift()
    mon = RxMonitor(codec, (*contract.SENSOR_SET, "BENCH_STATUS"), timeout_factor=10.0)
    decode, update, values = codec.decode, mon.update, mon.values
    set_ids = {codec.frame_id(n) for n in contract.SENSOR_SET}
    last_set_id = codec.frame_id(contract.SENSOR_SET[-1])
    status_id = codec.frame_id("BENCH_STATUS")
    samples: list[float] = []
    clock = time.perf_counter
    k = 0
    t0 = None
    gc.disable()
    try:
        for fid, data in frames:
            if fid not in set_ids and fid != status_id:
                continue
            if t0 is None:
                t0 = clock()
            update(decode(fid, data), k * 1e-3)
            if fid != last_set_id:
                continue
            sp, act, tq, st = values("BENCH_SPEED"), values("BENCH_ACTUATOR"), values("BENCH_TORQUE"), values("BENCH_STATUS")
            m = Measurement(k * 1e-3, sp["PsSpeed"], st["Clutch1Speed"], sp["Clutch2Speed"], sp["WheelSpeed"],
                            act["Act1Angle"], act["Act1Force"], act["Act2Angle"], act["Act2Force"], tq["PsTorque"], tq["DriveTorque"])
            cmd = ctrl.step(m)
            codec.encode("CTRL_CMD", {"PmsmTorqueCmd": cmd.t_ps_nm, "Act1ForceCmd": cmd.force1_n,
                                      "Act2ForceCmd": cmd.force2_n, "CtrlMode": 2}, counter_of(k))
            samples.append(clock() - t0)
            t0 = None
            k += 1
    finally:
        gc.enable()
    return {"cycles": k, **_us(samples)}


def bench_lockstep_virtual(out: Path) -> tuple[dict[str, object], dict[str, object]]:
    """The cooperative soft-HIL loop on the virtual bus, timed; plus the service's per-cycle time."""
    from brdct_hil import softhil
    from brdct_hil.bus.interfaces import load_node_config
    from brdct_hil.bus.timing import StopFlag
    from brdct_hil.service import ControllerService

    node, ctrl_cfg = softhil._prepare(load_node_config(), "virtual", "lockstep", None)
    per_cycle: list[float] = []
    orig_receive = ControllerService.receive
    state = {"t0": None}

    def receive(self, msg, t_s):  # type: ignore[no-untyped-def]
        if state["t0"] is None:
            state["t0"] = time.perf_counter()
        k = self.k
        orig_receive(self, msg, t_s)
        if self.k != k:
            per_cycle.append(time.perf_counter() - state["t0"])
        if self.k != k or msg.arbitration_id not in (0x110, 0x111, 0x112, 0x180):
            state["t0"] = None

    ControllerService.receive = receive  # type: ignore[method-assign]
    try:
        t = time.perf_counter()
        ctrl, ecu, _ = softhil._run_virtual(node, ctrl_cfg, out, StopFlag(), None)
        wall = time.perf_counter() - t
    finally:
        ControllerService.receive = orig_receive  # type: ignore[method-assign]
    sim = ecu["cycles"] * 1e-3
    return (
        {"sim_s": sim, "wall_s": round(wall, 3), "sim_s_per_wall_s": round(sim / wall, 3), "note": "one process, set-up included"},
        {"cycles": len(per_cycle), **_us(per_cycle)},
    )


def bench_lockstep_udp(out: Path) -> dict[str, object]:
    from brdct_hil.softhil import run_softhil

    t = time.perf_counter()
    res = run_softhil(out_dir=out, interface="udp_multicast", plot=False, timeout_s=300.0)
    wall = time.perf_counter() - t
    sim = res.ecu["cycles"] * 1e-3
    return {"sim_s": sim, "wall_s": round(wall, 3), "sim_s_per_wall_s": round(sim / wall, 3),
            "note": "two processes, interpreter start-up and imports included"}


def bench_realtime(out: Path) -> dict[str, object]:
    from brdct_hil.softhil import run_softhil

    res = run_softhil(out_dir=out, mode="realtime", plot=False)
    doc: dict[str, object] = {}
    for node in ("controller", "ecu"):
        t = res.timing[node]
        doc[node] = {
            "ticks": t["ticks"], "overruns": t["overruns"], "skipped": t["skipped"],
            "period_jitter_us": {k: None if v is None else round(v, 1) for k, v in t["jitter_us"].items()},
            "wake_lateness_us": {k: None if v is None else round(v, 1) for k, v in t["lateness_us"].items()},
        }  # fmt: skip
    m = res.metrics
    doc["shift_completed"] = bool(m["locked_up"]) and not m["diverged"]  # clutch 2 locked (plant truth), no divergence
    doc["controller_fault_bits"] = res.controller["fault_bits"]
    doc["rms_slip_error_rad_s"] = m["rms_slip_error_rad_s"]
    doc["rms_drive_torque_error_nm"] = m["rms_drive_torque_error_nm"]
    return doc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="folder for the runs' files (default: a temporary folder)")
    ap.add_argument("--no-udp", action="store_true", help="skip the two-process udp_multicast run")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = args.out or Path(tmp)
        lockstep_v, service_cycle = bench_lockstep_virtual(base / "lockstep")
        doc: dict[str, object] = {
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cycle_us": bench_cycle(base / "lockstep" / "runlog.blf"),
            "service_cycle_us": service_cycle,
            "lockstep": {"virtual": lockstep_v},
        }
        if not args.no_udp:
            doc["lockstep"]["udp_multicast"] = bench_lockstep_udp(base / "udp")  # type: ignore[index]
        doc["realtime_1khz_virtual"] = bench_realtime(base / "realtime")
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
