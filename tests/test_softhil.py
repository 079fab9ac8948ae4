"""Soft-HIL: controller service + virtual bench meeting only on a CAN bus.

Lockstep on python-can's ``virtual`` bus reproduces the offline loop (``run_offline``); runs are
identical run to run, in one process and across two processes on ``udp_multicast``; bad frames
injected on the bus are counted, logged and change nothing; a realtime run completes.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from brdct_hil import cli
from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.e2e import counter_of
from brdct_hil.bus.runlog import count_frames
from brdct_hil.metrics import METRIC_KEYS, compute_metrics
from brdct_hil.simulate import TRACE_COLUMNS
from brdct_hil.softhil import run_softhil

RATIO_KEYS = (
    "rms_slip_error_rad_s",
    "rms_drive_torque_error_nm",
    "rms_d_error_n",
    "rms_tv_error_nm",
    "peak_abs_d_n",
    "peak_abs_tv_nm",
    "tp_duration_s",
    "ip_duration_s",
)


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """``brdct-hil softhil --out DIR`` (the default: virtual bus, lockstep, proposed law)."""
    out = tmp_path_factory.mktemp("softhil")
    code = cli.main(["softhil", "--out", str(out)])
    assert code == 0
    return {"out": out, "metrics": json.loads((out / "metrics.json").read_text())}


@pytest.fixture(scope="module")
def offline(ctrl_cfg, plant_cfg):  # type: ignore[no-untyped-def]
    from brdct_hil.simulate import run_offline

    trace = run_offline(ctrl_cfg, plant_cfg, law="proposed")
    return trace, compute_metrics(trace.data, ctrl_cfg, "proposed")


@pytest.mark.slow
def test_softhil_writes_everything(lockstep: dict, capsys: pytest.CaptureFixture[str]) -> None:
    out, m = lockstep["out"], lockstep["metrics"]
    assert tuple(m)[: len(METRIC_KEYS)] == METRIC_KEYS and set(m) - set(METRIC_KEYS) == {"sensor_tare"}  # controller.yaml tare
    assert m["sensor_tare"]["applied"] and m["law"] == "proposed" and m["diverged"] is False
    with open(out / "trace.csv", encoding="utf-8") as f:
        head = next(csv.reader(f))
        rows = sum(1 for _ in f)
    assert tuple(head) == TRACE_COLUMNS and rows == 2600
    for name in ("shift.png", "runlog.blf", "runlog_decoded.csv", "rx_stats.json", "ecu_rx_stats.json", "ctrl_trace.csv", "ecu_truth.csv"):
        assert (out / name).is_file(), name
    stats = json.loads((out / "rx_stats.json").read_text())
    assert stats["messages"]["BENCH_SPEED"]["ok"] == 2600 and stats["unknown_ids"] == {}
    assert all(s["bad_crc"] == s["bad_counter"] == s["bad_dlc"] == 0 for s in stats["messages"].values())
    frames = count_frames(out / "runlog.blf")
    assert frames == {"rx": stats["frames_received"], "tx": stats["frames_sent"], "total": stats["frames_received"] + stats["frames_sent"]}
    with open(out / "runlog_decoded.csv", encoding="utf-8") as f:
        assert sum(1 for _ in f) - 1 == frames["total"]


@pytest.mark.slow
def test_lockstep_reproduces_offline_within_10_percent(lockstep: dict, offline, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Soft-HIL lockstep vs ``run_offline``, proposed law: every metric within 10 %.

    Same plant, same noise sequence (the bench draws one SensorModel sample per cycle, as the
    offline loop does), same controller, same order of operations (sensors of t_k -> command k
    -> zero-order hold over one period). What differs is only what the bus does to the
    numbers, and test_lockstep_is_the_offline_loop_plus_the_bus_exactly shows that nothing else
    differs:

    * quantisation by the DBC: speeds 0.01 rad/s (the noise is 0.005 rad/s), angles 2e-5 rad
      (10x the 2e-6 rad noise), forces 0.5 N, torques 0.01 / 0.05 N m; commands 0.01 N m and
      0.25 N; sensors clipped to their DBC range (the clutch-2 angle noise below its end stop);
    * clutch-1 speed comes in the 10 ms BENCH_STATUS frame; the service carries it forward
      with the 1 ms clutch-2 speed times the gear-ratio quotient, so it is fresh but carries
      another noise realisation (that of the clutch-2 speed) in between.

    The metrics are noise-realisation sensitive: over sensor seeds 1..6 offline RMS slip error
    alone spans 0.25..0.35 rad/s, so these few-percent perturbations move it by a few percent
    (about +7 % slip, +4 % T_d, +5 % d error with the current core; quantisation alone: under 1 %
    on the tracking errors, about +6 % on the d error, the angle quantum being 10x its noise).

    Measured with the ``ideal`` sensor set (config/scenarios/sensors_ideal.yaml on both sides).
    With the realistic bench sensors (the default) the TP->IP hand-over is sensitive to these
    perturbations (the bus's clutch-1 speed starts the shift 20 ms earlier; slip 0.143 vs
    0.064 rad/s offline, README): there the soft-HIL run must still lock up and stay within the
    paper's figures.
    """
    from brdct_hil.scenario import run_scenario_offline

    ideal = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "sensors_ideal.yaml"
    res = run_softhil(out_dir=tmp_path, plot=False, scenario=ideal)
    ref = run_scenario_offline(ideal, "proposed")[1]
    got = res.metrics
    assert got["diverged"] is False and ref["diverged"] is False
    for key in RATIO_KEYS:
        assert got[key] == pytest.approx(ref[key], rel=0.10), (key, got[key], ref[key])
    assert got["max_sensitivity_db"] == ref["max_sensitivity_db"]
    real = lockstep["metrics"]
    assert real["locked_up"] and not real["diverged"] and offline[1]["locked_up"]
    assert real["rms_slip_error_rad_s"] <= 0.33 and real["rms_drive_torque_error_nm"] <= 8.0  # paper Fig. 11


@pytest.mark.slow
def test_lockstep_is_the_offline_loop_plus_the_bus_exactly(lockstep: dict, ctrl_cfg, plant_cfg) -> None:  # type: ignore[no-untyped-def]
    """The offline loop with the bus's effects applied by hand (DBC encode/decode of every
    sensor and command frame, sensor clipping, clutch-1 speed every 10th cycle carried forward
    with the clutch-2 speed) gives the soft-HIL trace bit for bit: the bus adds nothing else."""
    from brdct_hil.control.controller import Measurement, ShiftController
    from brdct_hil.model.ballramp import BallRamp
    from brdct_hil.simulate import Trace, trace_row
    from sim_ecu.plant import BrdctPlant, PlantCommand, SensorModel

    codec = BusCodec.default()

    def bus(frame: str, values: dict[str, float], clip: bool = True) -> dict[str, float]:
        if clip:
            values = {s: min(max(v, codec.signal_range(frame, s)[0]), codec.signal_range(frame, s)[1]) for s, v in values.items()}
        return codec.decode(codec.frame_id(frame), codec.encode(frame, values, 0)).signals

    ctrl = ShiftController(ctrl_cfg)
    plant, noise = BrdctPlant(plant_cfg), SensorModel(plant_cfg)
    shift, dt = ctrl_cfg.shift, ctrl_cfg.sample_time_s
    plant.preload(PlantCommand(shift.t_ps_nm, shift.clamp_force_n, shift.open_force_n))
    ctrl.request_shift()
    n_sub = max(1, round(dt / plant_cfg.integration_step_s))
    plant.dt = dt / n_sub
    nominal = BallRamp(ctrl_cfg.ballramp)
    r = ctrl_cfg.powertrain.ratio1 / ctrl_cfg.powertrain.ratio2
    trace = Trace()
    c1 = c2_ref = 0.0
    for k in range(int(round(plant_cfg.duration_s / dt))):
        true_s = plant.sensors()
        true_s.t_s = k * dt  # the bench stamps cycle k with k * period (the plant sums its steps)
        s = noise(true_s)
        sp = bus("BENCH_SPEED", {"PsSpeed": s.w_ps_rad_s, "Clutch2Speed": s.w_c2_rad_s, "WheelSpeed": s.w_v_rad_s})
        act = bus("BENCH_ACTUATOR", {"Act1Angle": s.theta1_rad, "Act2Angle": s.theta2_rad, "Act1Force": s.force1_n, "Act2Force": s.force2_n})
        tq = bus("BENCH_TORQUE", {"PsTorque": s.t_ps_nm, "DriveTorque": s.t_d_nm})
        if k % 10 == 0:
            c1 = bus("BENCH_STATUS", {"Clutch1Speed": s.w_c1_rad_s, "BenchState": 0, "CtrlHeartbeatLost": 0,
                                      "Clutch1Temp": 300.0, "Clutch2Temp": 300.0})["Clutch1Speed"]
            c2_ref = sp["Clutch2Speed"]
        m = Measurement(k * dt, sp["PsSpeed"], c1 + r * (sp["Clutch2Speed"] - c2_ref), sp["Clutch2Speed"], sp["WheelSpeed"],
                        act["Act1Angle"], act["Act1Force"], act["Act2Angle"], act["Act2Force"], tq["PsTorque"], tq["DriveTorque"])
        cmd = ctrl.step(m)
        trace.append(trace_row(nominal, true_s, plant.truth(), int(cmd.phase), cmd))
        q = bus("CTRL_CMD", {"PmsmTorqueCmd": cmd.t_ps_nm, "Act1ForceCmd": cmd.force1_n, "Act2ForceCmd": cmd.force2_n, "CtrlMode": 2}, clip=False)
        plant.set_command(PlantCommand(q["PmsmTorqueCmd"], q["Act1ForceCmd"], q["Act2ForceCmd"]))
        for _ in range(n_sub):
            plant.step()
    with open(lockstep["out"] / "trace.csv", encoding="utf-8") as f:
        rows = list(csv.reader(f))[1:]
    got = np.array(rows, dtype=float)
    want = np.array([trace[c] for c in TRACE_COLUMNS], dtype=float).T
    assert got.shape == want.shape
    np.testing.assert_array_equal(got, want)  # NaN == NaN here, every other value bit for bit


@pytest.mark.slow
def test_lockstep_identical_run_to_run_virtual(lockstep: dict, tmp_path: Path) -> None:
    res = run_softhil(out_dir=tmp_path, plot=False)
    assert sha(res.files["trace"]) == sha(lockstep["out"] / "trace.csv")
    assert res.metrics == lockstep["metrics"]


@pytest.mark.slow
def test_lockstep_identical_across_processes_udp_multicast(lockstep: dict, tmp_path: Path) -> None:
    """`brdct-hil sim-ecu` and `brdct-hil run` as two OS processes on a loopback multicast group:
    two runs give the same trace hash, and the same as the one-process virtual-bus run."""
    hashes = []
    for i in range(2):
        res = run_softhil(out_dir=tmp_path / f"udp{i}", interface="udp_multicast", plot=False, timeout_s=120.0)
        assert res.controller["end_reason"] == "supervisor stop" and res.ecu["end_reason"] == "scenario complete"
        assert res.controller["cycles"] == res.ecu["cycles"] == 2600
        assert res.controller["rx_stats"]["echoes_dropped"] > 0  # udp loops our own frames back: filtered
        hashes.append(sha(res.files["trace"]))
        frames = count_frames(res.files["runlog"])
        assert frames["total"] == res.controller["frames_rx"] + res.controller["frames_tx"]
    assert hashes[0] == hashes[1] == sha(lockstep["out"] / "trace.csv")


@pytest.mark.slow
def test_injected_bad_frames_are_counted_logged_and_harmless(lockstep: dict, tmp_path: Path) -> None:
    codec = BusCodec.default()
    import can

    def inject(bus: can.BusABC, k: int) -> None:
        if k not in (100, 1200):  # first gear and inside the inertia phase
            return
        good = bytearray(codec.encode("BENCH_SPEED", {"PsSpeed": 650.0, "Clutch2Speed": 1.0, "WheelSpeed": -3.0}, counter_of(k + 1)))
        good[7] ^= 0x01
        torque = codec.encode("BENCH_TORQUE", {"PsTorque": -300.0, "DriveTorque": 1500.0}, counter_of(k - 1))  # repeats k-1's counter
        for fid, data in ((0x110, bytes(good)), (0x111, b"\x00" * 7), (0x555, b"\xde\xad"), (0x112, torque)):
            bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    res = run_softhil(out_dir=tmp_path, plot=False, injector=inject)
    stats = json.loads((tmp_path / "rx_stats.json").read_text())
    msgs = stats["messages"]
    assert msgs["BENCH_SPEED"]["bad_crc"] == 2 and msgs["BENCH_ACTUATOR"]["bad_dlc"] == 2
    assert msgs["BENCH_TORQUE"]["bad_counter"] == 2 and stats["unknown_ids"] == {"0x555": 2}
    assert msgs["BENCH_SPEED"]["ok"] == 2600 and res.controller["fault_bits"] & ~(1 << 12) == 0  # only the final stop
    # the run went on untouched: same trace as the clean run
    assert sha(res.files["trace"]) == sha(lockstep["out"] / "trace.csv")
    # and the run log kept everything received, bad frames included
    frames = count_frames(res.files["runlog"])
    assert frames["rx"] == stats["frames_received"] == json.loads((lockstep["out"] / "rx_stats.json").read_text())["frames_received"] + 8
    with open(tmp_path / "runlog_decoded.csv", encoding="utf-8") as f:
        status = [row["status"] for row in csv.DictReader(f)]
    assert status.count("bad_crc") == 2 and status.count("bad_dlc") == 2 and status.count("unknown_id") == 2


@pytest.mark.slow
def test_issue9_every_node_sends_the_id_format_the_dbc_gives(lockstep: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With every DBC frame made 29-bit, controller and bench still meet (each sends and accepts only the
    DBC's format) and the shift is the same bit for bit. (The shipped contract fixes 11-bit IDs; this
    runs under a contract with the same numbers as 29-bit IDs.)"""
    import re
    from dataclasses import replace

    from brdct_hil.bus import contract

    from brdct_hil.bus.interfaces import load_node_config

    dbc = tmp_path / "ext.dbc"
    text = BusCodec.default().path.read_text(encoding="utf-8")
    monkeypatch.setattr(contract, "REQUIRED", {k: replace(v, extended=True) for k, v in contract.REQUIRED.items()})
    dbc.write_text(re.sub(r"\b(BO_|SG_|VAL_) (\d+)\b", lambda m: f"{m[1]} {int(m[2]) | 0x80000000}", text), encoding="utf-8")
    assert all(m.is_extended_frame for m in BusCodec(dbc).database.messages)
    node = load_node_config()
    node = replace(node, dbc=dbc, timing=replace(node.timing, busload_limit_percent=80.0))  # 29-bit frames are longer
    res = run_softhil(node, out_dir=tmp_path / "o", plot=False)
    assert sha(res.files["trace"]) == sha(lockstep["out"] / "trace.csv")
    stats = json.loads((tmp_path / "o" / "rx_stats.json").read_text())
    assert stats["unknown_ids"] == {} and stats["messages"]["BENCH_SPEED"]["ok"] == 2600
    with open(tmp_path / "o" / "runlog_decoded.csv", encoding="utf-8") as f:
        ids = {row["id"] for row in csv.DictReader(f)}
    assert ids == {"0x00000080", "0x00000100", "0x00000110", "0x00000111", "0x00000112", "0x00000180", "0x00000190"}


@pytest.mark.slow
def test_realtime_virtual_completes(tmp_path: Path) -> None:
    """1 kHz realtime on the virtual bus (bench thread + controller thread, each on its own
    absolute-deadline ticker, one interpreter). Overruns and period jitter are reported, not
    bounded here (a shared machine); see benchmarks/realtime.py. Two 1 kHz loops share one
    interpreter lock here: on a loaded host the controller's inputs go stale before it can arm and
    the bench gives up ("no armed controller within 10 s": 1 in 3 runs on 2026-12-15's host, with and
    without that day's changes). That one failure is a host stall and is repeated, at most five
    times, like the two-process test's RX_TIMEOUT; any other failure fails at once. Its other face:
    the bench gave up first and the controller reports it silent (2026-12-16's slower host: 3 of 5
    runs, the controller reading its frames 0.5 s late, old code and new alike)."""
    from brdct_hil.service import ServiceError
    from sim_ecu.ecu import EcuError

    from tests.realtime_helpers import frozen_gc

    for attempt in range(6):
        out = tmp_path / f"run{attempt}"
        try:
            with frozen_gc():  # as a realtime node's: a full-suite collection stalls both loops
                res = run_softhil(out_dir=out, interface="virtual", mode="realtime", plot=False)
            break
        except (EcuError, ServiceError) as exc:
            stall = "no armed controller" in str(exc) or "the bench went silent" in str(exc)
            if not stall:
                raise
            if attempt == 5:  # six host stalls in a row: this host cannot run the two loops in one interpreter
                pytest.skip(f"host too slow for two 1 kHz loops in one interpreter: 6 of 6 runs stalled ({exc})")
    tmp_path = out
    timing = json.loads((tmp_path / "timing.json").read_text())
    for node in ("controller", "ecu"):
        t = timing[node]
        assert t["period_s"] == 0.001 and t["ticks"] > 2000 and t["overruns"] >= 0
        assert set(t["jitter_us"]) == {"p50", "p99", "max"} and t["jitter_us"]["p50"] is not None
    assert res.ecu["cycles"] == 2600 and res.ecu["end_reason"] == "scenario complete"
    assert res.controller["end_reason"] == "supervisor stop"
    # issue 13: run log, decoded CSV and traces went through the writer threads, and nothing was dropped
    assert res.controller["writer_drops"] == 0 and res.controller["rx_stats"]["writer"]["mode"] == "thread"
    assert res.ecu["rx_stats"]["writer"]["writer_drops"] == 0
    assert tuple(res.metrics)[: len(METRIC_KEYS)] == METRIC_KEYS and set(res.metrics) - set(METRIC_KEYS) == {"sensor_tare"}
    assert len(res.trace) == 2600
    assert all(math.isfinite(v) for v in res.trace["w_ps_rad_s"])


def test_softhil_rejects_injection_outside_virtual_lockstep(tmp_path: Path) -> None:
    from brdct_hil.errors import UserError

    with pytest.raises(UserError, match="frame injection needs"):
        run_softhil(out_dir=tmp_path, mode="realtime", injector=lambda bus, k: None)


def test_interface_auto_picks_one_interpreter_per_realtime_node() -> None:
    """Two 1 kHz loops under one interpreter lock fall behind (the in-process realtime run failed
    every time on a 2-core machine): auto runs realtime as two processes, lockstep in one."""
    from brdct_hil.errors import UserError
    from brdct_hil.softhil import resolve_interface

    assert resolve_interface("auto", "lockstep") == "virtual"
    assert resolve_interface("auto", "realtime") == "udp_multicast"
    assert resolve_interface("virtual", "realtime") == "virtual"  # kept, with a warning
    assert resolve_interface("udp_multicast", "lockstep") == "udp_multicast"
    with pytest.raises(UserError, match="--interface 'can0'"):
        resolve_interface("can0", "lockstep")


@pytest.mark.slow
def test_realtime_default_runs_two_processes_and_shifts(tmp_path: Path) -> None:
    """``mode="realtime"`` with the default interface: two processes on loopback udp_multicast;
    the shift completes and locks up, every frame is logged, each node on a CPU of its own with the
    realtime set-up of config/softhil.yaml (SCHED_OTHER where not permitted), on a shared machine: a
    run in which a node was descheduled past the 10 ms freshness bound trips
    RX_TIMEOUT (as it must) and is repeated, at most five times (2026-12-16's slower host: about 1 run
    in 2 tripped, old code and new alike); any other failure fails at once."""
    from brdct_hil.bus.contract import FaultBit

    for attempt in range(6):
        res = run_softhil(out_dir=tmp_path / f"run{attempt}", mode="realtime", plot=False)
        assert res.interface == "udp_multicast" and (tmp_path / f"run{attempt}" / "softhil_config.yaml").is_file()
        assert res.controller["writer_drops"] == 0 and res.ecu["rx_stats"]["writer"]["writer_drops"] == 0
        assert res.ecu["end_reason"] == "scenario complete", res.ecu
        if res.controller["failure"] is None:
            break
        assert res.controller["fault_bits"] & FaultBit.RX_TIMEOUT, res.controller["failure"]  # a host stall, nothing else
    else:  # six RX_TIMEOUTs in a row: the host held a node up past the freshness bound in every run
        pytest.skip(f"host too slow: 6 of 6 two-process runs tripped RX_TIMEOUT ({res.controller['failure']})")
    assert res.controller["failure"] is None, res.controller["failure"]
    assert res.metrics["shift_started"] and res.metrics["locked_up"]
    out = tmp_path / f"run{attempt}"
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) >= 2:  # softhil.yaml's realtime set-up names no CPU: each node its own (node_cpus)
        ctrl_rt = yaml.safe_load((out / "softhil_config.yaml").read_text())["realtime"]
        bench_rt = yaml.safe_load((out / "softhil_bench_config.yaml").read_text())["realtime"]
        assert (ctrl_rt["cpus"], bench_rt["cpus"]) == ([cpus[-1]], [cpus[-2]])
        assert f"affinity [{cpus[-1]}]" in res.controller["rx_stats"]["realtime"]["applied"]
        assert f"affinity [{cpus[-2]}]" in res.ecu["rx_stats"]["realtime"]["applied"]


@pytest.mark.parametrize(("key", "value", "expect"), [("dbc", "missing.dbc", "DBC file not found"),
                                                      ("controller", ".", "controller config is not a file"),
                                                      ("safety", "nope.yaml", "safety config not found")])  # fmt: skip
def test_a_missing_input_file_is_one_line_exit_2(tmp_path: Path, capsys, key: str, value: str, expect: str) -> None:  # type: ignore[no-untyped-def]
    """A review: a node config naming a missing DBC or controller file gave softhil a FileNotFoundError traceback
    (its run-folder copy of the inputs came before any load); run and sim-ecu said it in one line, exit 2."""
    data = yaml.safe_load((Path(cli.__file__).resolve().parents[1] / "config" / "softhil.yaml").read_text(encoding="utf-8"))
    cfg_dir = Path(cli.__file__).resolve().parents[1] / "config"
    for k in ("controller", "plant", "safety", "dbc"):
        if isinstance(data.get(k), str):
            data[k] = str(cfg_dir / data[k]) if k != "dbc" else str((cfg_dir / data[k]).resolve())
    data[key] = str(tmp_path / value)
    path = tmp_path / "node.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    code = cli.main(["softhil", "--config", str(path), "--no-plot", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and expect in err and "Traceback" not in err, (code, err)


def test_a_controller_that_never_armed_is_exit_1_with_the_reason(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """A review: with BENCH_STATUS never arriving the controller never armed and softhil exited 0 (its first
    fault "none" was taken for a safe-state reaction); the missing shift is an error naming the arming refusal."""
    code = cli.main(["softhil", "--no-plot", "--out", str(tmp_path / "out"), "--inject", "drop:BENCH_STATUS@0.0s+inf"])
    err = capsys.readouterr().err
    assert code == 1, err
    assert "cannot shift: the controller never armed (BENCH_STATUS: never received)" in err, err
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text(encoding="utf-8"))
    assert not metrics["shift_started"] and metrics["no_shift_reason"].startswith("the controller never armed"), metrics


def test_a_dbc_error_names_the_users_file_not_the_run_folders_copy(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    cfg_dir = Path(cli.__file__).resolve().parents[1] / "config"
    data = yaml.safe_load((cfg_dir / "softhil.yaml").read_text(encoding="utf-8"))
    for k in ("controller", "plant", "safety"):
        data[k] = str(cfg_dir / data[k])
    dbc = tmp_path / "mine.dbc"
    text = (cfg_dir.parent / "dbc" / "brdct_bench.dbc").read_text(encoding="utf-8")
    dbc.write_text(text.replace('BA_ "GenMsgCycleTime" BO_ 384 10;', 'BA_ "GenMsgCycleTime" BO_ 384 10000;'), encoding="utf-8")
    data["dbc"] = str(dbc)
    path = tmp_path / "node.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    code = cli.main(["softhil", "--config", str(path), "--no-plot", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and f"{dbc}: does not meet the bus contract" in err and "run_bench.dbc" not in err, err
