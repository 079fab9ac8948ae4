"""Virtual bench ECU driven frame by frame by a hand-written controller on a virtual bus."""

from __future__ import annotations

import csv
import subprocess
import sys
import time
import uuid
from dataclasses import replace
from pathlib import Path

import can
import pytest

from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.contract import BenchState, CtrlMode, ModeRequest, ShiftRequest
from brdct_hil.bus.e2e import counter_of, e2e_crc
from brdct_hil.bus.interfaces import load_node_config, open_bus
from sim_ecu.ecu import BenchEcu
from sim_ecu.plant import BrdctPlant, PlantCommand, SensorModel

REPO = Path(__file__).resolve().parents[1]


def test_sim_ecu_does_not_import_the_controller_core() -> None:
    code = (
        "import sys, sim_ecu.ecu, sim_ecu.cli, sim_ecu.plant\n"
        "bad = sorted(m for m in sys.modules if m.startswith(('brdct_hil.control', 'brdct_hil.simulate', 'brdct_hil.service')))\n"
        "print(bad); sys.exit(1 if bad else 0)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stdout + res.stderr


class Ctrl:
    """A hand-written controller: heartbeat and commands."""

    def __init__(self, codec: BusCodec, bus: can.BusABC) -> None:
        self.codec, self.bus, self.n_status = codec, bus, 0

    def heartbeat(self) -> None:
        data = self.codec.encode("CTRL_STATUS", {"ShiftPhase": 0, "Armed": 1, "FaultBits": 0, "CycleCounter": 0}, counter_of(self.n_status))
        self.n_status += 1
        self.bus.send(can.Message(arbitration_id=0x190, data=data, is_extended_id=False))

    def command(self, counter: int, t_ps: float = 17.0, f1: float = 250.0, f2: float = 0.0, mode: int = CtrlMode.LOCKSTEP,
                corrupt: bool = False) -> None:
        sig = {"PmsmTorqueCmd": t_ps, "Act1ForceCmd": f1, "Act2ForceCmd": f2, "CtrlMode": min(mode, 2)}
        data = bytearray(self.codec.encode("CTRL_CMD", sig, counter))
        if mode > 2:  # a reserved mode the DBC range does not allow: patch the nibble, recompute the CRC
            data[5] = (data[5] & 0x0F) | (mode << 4)
            data[7] = e2e_crc(self.codec.data_id("CTRL_CMD"), data[:7])
        if corrupt:
            data[7] ^= 0xFF
        self.bus.send(can.Message(arbitration_id=0x100, data=bytes(data), is_extended_id=False))

    def received(self) -> list:
        out = []
        while (m := self.bus.recv(0.0)) is not None:
            out.append(self.codec.decode(m.arbitration_id, m.data))
        return out


@pytest.fixture
def rig(tmp_path: Path, codec: BusCodec, plant_cfg):  # type: ignore[no-untyped-def]
    def make(**ecu_changes):  # type: ignore[no-untyped-def]
        node = load_node_config()
        node = replace(node, bus=replace(node.bus, channel=f"ecu-{uuid.uuid4()}"),
                       ecu=replace(node.ecu, **ecu_changes), timeouts=replace(node.timeouts, lockstep_reply_s=0.05))
        buses = [open_bus(node.bus), open_bus(node.bus)]
        made.append(buses)
        ecu = BenchEcu(node, buses[0], tmp_path, plant_cfg=plant_cfg, codec=codec)
        ecu.open()
        made_ecus.append(ecu)
        return ecu, Ctrl(codec, buses[1])

    made: list = []
    made_ecus: list = []
    yield make
    for e in made_ecus:
        e.close()
    for pair in made:
        for b in pair:
            b.shutdown()


def _quantise(codec: BusCodec, frame: str, signal: str, value: float) -> float:
    data = codec.encode(frame, {s: (value if s == signal else codec.signal_range(frame, s)[0]) for s in codec.signal_names(frame)}, 0)
    return codec.decode(codec.frame_id(frame), data).signals[signal]


def test_handshake_then_sets_tagged_with_the_cycle(rig, codec: BusCodec, plant_cfg) -> None:  # type: ignore[no-untyped-def]
    ecu, ctrl = rig()
    assert not ecu.poll() and ctrl.received() == []  # waits for the controller's heartbeat
    ctrl.heartbeat()
    assert ecu.poll()
    got = ctrl.received()
    assert [f.name for f in got] == ["SUPERVISOR_REQ", "BENCH_STATUS", "BENCH_SPEED", "BENCH_ACTUATOR", "BENCH_TORQUE"]
    sup = got[0].signals
    assert (sup["ModeRequest"], sup["ShiftRequest"]) == (ModeRequest.RUN, ShiftRequest.UPSHIFT_1_2)
    assert got[1].signals["BenchState"] == BenchState.NORMAL and [f.counter for f in got[2:]] == [0, 0, 0]
    # the published values are the bench's noisy sensors, quantised by the DBC
    plant, noise = BrdctPlant(plant_cfg), SensorModel(plant_cfg)
    plant.preload(PlantCommand(17.0, 250.0, 0.0))
    s = noise(plant.sensors())
    speed = got[2].signals
    assert speed["PsSpeed"] == _quantise(codec, "BENCH_SPEED", "PsSpeed", s.w_ps_rad_s)
    assert speed["WheelSpeed"] == _quantise(codec, "BENCH_SPEED", "WheelSpeed", s.w_v_rad_s)
    assert got[3].signals["Act1Force"] == _quantise(codec, "BENCH_ACTUATOR", "Act1Force", s.force1_n)
    # at the end stop the encoder reads its zero error and noise, below 0 too: the DBC range starts at
    # -0.01 rad so that a negative zero error stays visible (the first-gear tare needs both signs)
    assert codec.signal_range("BENCH_ACTUATOR", "Act2Angle")[0] == pytest.approx(-0.01)
    assert got[3].signals["Act2Angle"] == _quantise(codec, "BENCH_ACTUATOR", "Act2Angle", s.theta2_rad)
    ctrl.command(0, corrupt=True)  # bad CRC: not a reply
    assert not ecu.poll() and ecu.k == 0 and ecu.cmd_rx.stats().messages["CTRL_CMD"].bad_crc == 1
    for k in range(1, 12):
        ctrl.command(counter_of(k - 1))
        if k % 10 == 1:
            ctrl.heartbeat()
        assert ecu.poll() and ecu.k == k
        got = ctrl.received()
        assert [f.counter for f in got if f.name in ("BENCH_SPEED", "BENCH_ACTUATOR", "BENCH_TORQUE")] == [counter_of(k)] * 3
        assert ("BENCH_STATUS" in [f.name for f in got]) == (k % 10 == 0)
    assert ecu.plant.t == pytest.approx(0.011) and ecu.state == BenchState.NORMAL


def test_safe_mode_command_applies_safe_values(rig) -> None:  # type: ignore[no-untyped-def]
    ecu, ctrl = rig(safe_force_n=-50.0)
    ctrl.heartbeat()
    ecu.poll()
    ctrl.command(0, mode=CtrlMode.SAFE)
    ecu.poll()
    assert ecu.cmd == PlantCommand(0.0, -50.0, -50.0) and ecu.state == BenchState.NORMAL
    ctrl.command(1, t_ps=20.0, mode=7)  # reserved value: treated as safe
    ecu.poll()
    assert ecu.cmd.t_ps_nm == 0.0
    ctrl.command(2, t_ps=20.0)
    ecu.poll()
    assert ecu.cmd == PlantCommand(20.0, 250.0, 0.0)


def test_heartbeat_loss_enters_latched_safe_state(rig, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    ecu, ctrl = rig()
    ctrl.heartbeat()
    ecu.poll()
    for k in range(70):  # replies keep coming, but CTRL_STATUS stopped at t = 0 (timeout 50 ms)
        ctrl.command(counter_of(k))
        ecu.poll()
    assert ecu.state == BenchState.SAFE_STATE and ecu.heartbeat_lost and ecu.safe_reason == "controller heartbeat lost"
    got = [f for f in ctrl.received() if f.name == "BENCH_STATUS"]
    assert got[-1].signals["BenchState"] == BenchState.SAFE_STATE and got[-1].signals["CtrlHeartbeatLost"] == 1
    assert ecu.cmd == PlantCommand(0.0, 0.0, 0.0)
    ctrl.heartbeat()
    ctrl.command(counter_of(70))
    ecu.poll()
    assert ecu.state == BenchState.SAFE_STATE  # latched for the run
    ecu.close()
    rows = list(csv.DictReader(open(tmp_path / "ecu_truth.csv", encoding="utf-8")))
    assert rows[0]["bench_state"] == "0" and rows[-1]["bench_state"] == "1" and float(rows[-1]["cmd_t_ps_nm"]) == 0.0
    lost = next(int(r["k"]) for r in rows if r["heartbeat_lost"] == "1")
    assert 50 <= lost <= 52


def _cmd_payload(codec: BusCodec, counter: int) -> bytes:
    """A valid CTRL_CMD (40 Nm, 300 N: unlike every command the tests send) with ``counter``."""
    return codec.encode("CTRL_CMD", {"PmsmTorqueCmd": 40.0, "Act1ForceCmd": 300.0, "Act2ForceCmd": 0.0, "CtrlMode": CtrlMode.LOCKSTEP}, counter)


def _not_obeyed_then_real_reply(ecu: BenchEcu, ctrl: Ctrl) -> None:
    assert not ecu.poll() and ecu.k == 0  # no reply for cycle 0 yet
    stats = ecu.cmd_rx.stats()
    assert stats.messages["CTRL_CMD"].received == 0
    ctrl.command(0)  # the real 11-bit CTRL_CMD
    assert ecu.poll() and ecu.k == 1 and ecu.cmd == PlantCommand(17.0, 250.0, 0.0)


def test_issue9_bench_ignores_a_29bit_ctrl_cmd_alias(rig, codec: BusCodec) -> None:  # type: ignore[no-untyped-def]
    ecu, ctrl = rig()
    ctrl.heartbeat()
    ecu.poll()  # set 0 out, waiting for CTRL_CMD counter 0
    ctrl.bus.send(can.Message(arbitration_id=codec.frame_id("CTRL_CMD"), is_extended_id=True, data=_cmd_payload(codec, 0)))
    _not_obeyed_then_real_reply(ecu, ctrl)
    assert ecu.rx_stats()["unknown_ids"] == {"0x00000100": 1}


def test_issue9_bench_counts_remote_fd_and_error_frames_with_the_ctrl_cmd_id(rig, codec: BusCodec) -> None:  # type: ignore[no-untyped-def]
    ecu, ctrl = rig()
    ctrl.heartbeat()
    ecu.poll()
    fid = codec.frame_id("CTRL_CMD")
    ctrl.bus.send(can.Message(arbitration_id=fid, is_extended_id=False, is_fd=True, data=_cmd_payload(codec, 0)))
    ctrl.bus.send(can.Message(arbitration_id=fid, is_extended_id=False, is_remote_frame=True, dlc=8))
    # 0x100 is also CAN_ERR_RESTARTED: an error frame's ID field holds error classes, never a frame ID
    ctrl.bus.send(can.Message(arbitration_id=fid, is_extended_id=False, is_error_frame=True, data=_cmd_payload(codec, 0)))
    _not_obeyed_then_real_reply(ecu, ctrl)
    doc = ecu.rx_stats()
    assert doc["not_data_frames"] == {"error_frame": {"0x100": 1}, "fd_mismatch": {"0x100": 1}, "remote_frame": {"0x100": 1}}
    assert doc["messages"]["CTRL_CMD"]["bad_dlc"] == 0 and doc["unknown_ids"] == {}


def test_lockstep_reply_timeout_enters_safe_state_and_goes_on(rig) -> None:  # type: ignore[no-untyped-def]
    ecu, ctrl = rig()
    ctrl.heartbeat()
    ecu.poll()
    t0 = time.monotonic()
    while not ecu.poll():
        assert time.monotonic() - t0 < 2.0
    assert ecu.state == BenchState.SAFE_STATE and "no CTRL_CMD for cycle 0" in (ecu.safe_reason or "")
    assert ecu.k == 1
    assert ecu.poll() and ecu.k == 2  # in its safe state the bench no longer waits for replies


def test_scenario_end_sends_stop(rig) -> None:  # type: ignore[no-untyped-def]
    ecu, ctrl = rig(duration_s=0.02)
    ctrl.heartbeat()
    ecu.poll()
    for k in range(20):
        ctrl.command(counter_of(k))
        ecu.poll()
    assert ecu.done and ecu.end_reason == "scenario complete" and ecu.k == 20
    sup = [f for f in ctrl.received() if f.name == "SUPERVISOR_REQ"]
    assert sup[-1].signals["ModeRequest"] == ModeRequest.STOP and sup[-1].signals["ShiftRequest"] == ShiftRequest.NONE


def test_cli_sim_ecu_start_timeout_is_one_line(tmp_path: Path) -> None:
    import yaml

    from brdct_hil.params import CONFIG_DIR

    data = yaml.safe_load((CONFIG_DIR / "softhil.yaml").read_text())
    data.update(controller=str(CONFIG_DIR / "controller.yaml"), plant=str(CONFIG_DIR / "plant.yaml"), safety=str(CONFIG_DIR / "safety.yaml"))
    data["timeouts"]["start_s"] = 0.3
    cfg = tmp_path / "n.yaml"
    cfg.write_text(yaml.safe_dump(data), encoding="utf-8")
    res = subprocess.run([sys.executable, "-m", "brdct_hil", "sim-ecu", "--config", str(cfg), "--out", str(tmp_path)],
                         capture_output=True, text=True, cwd=REPO, timeout=60)
    assert res.returncode == 2 and res.stderr.count("\n") == 1
    assert "no controller heartbeat (CTRL_STATUS) within 0.3 s on virtual channel" in res.stderr


def test_realtime_init_point_reads_live_sensors(tmp_path: Path, codec: BusCodec) -> None:
    """While the bench holds its INIT point (realtime, no controller armed yet) the shafts still turn:
    the realistic encoders must not publish one frozen value (it did: the stuck-signal check then
    latched PsSpeed before arming and a two-process soft-HIL never armed)."""
    from sim_ecu.ecu import EcuError
    from sim_ecu.plant_params import load_plant

    pc = load_plant()
    assert pc.sensors.set == "realistic"
    node = load_node_config()
    node = replace(node, bus=replace(node.bus, channel=f"ecu-{uuid.uuid4()}"), timing=replace(node.timing, mode="realtime"),
                   timeouts=replace(node.timeouts, start_s=0.12))  # fmt: skip
    buses = [open_bus(node.bus), open_bus(node.bus)]
    try:
        with BenchEcu(node, buses[0], tmp_path, plant_cfg=pc, codec=codec) as ecu:  # closed: its writer thread ends
            with pytest.raises(EcuError, match="no armed controller"):
                ecu.run()
        speeds = []
        while (m := buses[1].recv(0.0)) is not None:
            dec = codec.decode(m.arbitration_id, m.data)
            if dec.name == "BENCH_SPEED":
                speeds.append(dec.signals["PsSpeed"])
    finally:
        for b in buses:
            b.shutdown()
    assert len(speeds) >= 60
    longest = run = 1
    for a, b in zip(speeds, speeds[1:]):
        run = run + 1 if a == b else 1
        longest = max(longest, run)
    assert len(set(speeds)) > 3 and longest < 20, (longest, sorted(set(speeds)))
    assert abs(sum(speeds) / len(speeds) - pc.initial_clutch1_rpm * 0.10471975511965977) < 0.5  # the held speed


def _sensor_values(ctrl: Ctrl) -> list[tuple[str, tuple[float, ...]]]:
    """The sensor-set frames the controller side received so far, decoded (``Ctrl.received``)."""
    return [(f.name, tuple(f.signals.values())) for f in ctrl.received() if f.name in ("BENCH_SPEED", "BENCH_ACTUATOR", "BENCH_TORQUE")]


@pytest.mark.parametrize("held_cycles", [3, 40])
def test_realtime_run_reads_the_lockstep_noise_whatever_the_hold_took(tmp_path: Path, codec: BusCodec, held_cycles: int) -> None:
    """The held INIT point's readings come from a sensor chain of their own: from k = 0 a realtime bench publishes
    the values a lockstep bench publishes (same plant, same commands), so benchmarks/realtime.py compares the
    shifts' timing, not two noise realisations (the held readings used to advance the run's chain by however many
    cycles the controller took to arm: the realtime shift started at another noise sample, its trigger crossed
    300 rpm 25 ms later)."""
    from sim_ecu.plant_params import load_plant

    pc = load_plant()
    assert pc.sensors.set == "realistic"
    base = load_node_config()
    n_run = 25
    got: dict[str, list] = {}
    for mode in ("lockstep", "realtime"):
        node = replace(base, bus=replace(base.bus, channel=f"ecu-{uuid.uuid4()}"), timing=replace(base.timing, mode=mode))
        buses = [open_bus(node.bus), open_bus(node.bus)]
        try:
            with BenchEcu(node, buses[0], tmp_path / mode, plant_cfg=pc, codec=codec) as ecu:
                ecu.open()
                if mode == "lockstep":
                    ctrl = Ctrl(codec, buses[1])
                    ctrl.heartbeat()
                    assert ecu.poll()
                    for k in range(1, n_run):
                        ctrl.command(counter_of(k - 1))  # the preload command, as the realtime bench holds it
                        if k % 10 == 1:
                            ctrl.heartbeat()
                        assert ecu.poll() and ecu.k == k
                else:  # the base loop's hooks, driven tick by tick (the controller's frames handed over at each tick)
                    ctrl = Ctrl(codec, buses[1])
                    ecu._rt_begin(0.0)
                    for n in range(held_cycles):
                        ecu._rt_cycle(n, n * ecu.period)
                    assert ecu.state == BenchState.INIT
                    _sensor_values(ctrl)  # the held point's frames
                    for n in range(held_cycles, held_cycles + n_run):
                        if (n - held_cycles) % 10 == 0:
                            ctrl.heartbeat()
                        ctrl.command(counter_of(n), mode=CtrlMode.ARMED)  # the preload command
                        while (m := buses[0].recv(0.0)) is not None:
                            ecu.receive(m, n * ecu.period)
                        ecu._rt_cycle(n, n * ecu.period)
                    assert ecu.state == BenchState.NORMAL and ecu.k == n_run - 1
                got[mode] = _sensor_values(ctrl)
        finally:
            for b in buses:
                b.shutdown()
    assert len(got["lockstep"]) == 3 * n_run
    assert got["realtime"] == got["lockstep"]
