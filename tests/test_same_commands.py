"""One contract for every place the controller core runs: same inputs, same commands.

The inputs are the bench's frames of the default lockstep soft-HIL shift, as its run log holds
them; the commands are the CTRL_CMD frames the controller service answered with in that run.
Each runner takes only the inputs and must give back those commands bit for bit:

* ``service``: a fresh :class:`~brdct_hil.service.ControllerService` in lockstep on a bus of
  its own, fed the recorded frames cycle by cycle;
* ``replay``: ``brdct-hil replay`` of the run log (its controller re-run);
* ``offline``: the core alone (:class:`~brdct_hil.control.controller.ShiftController` through
  :class:`~brdct_hil.bus.measure.MeasurementBuilder`), no bus, no safety layer.
"""

from __future__ import annotations

import csv
import uuid
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import can
import pytest

from brdct_hil import cli
from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.contract import SENSOR_SET, CtrlMode, ShiftRequest
from brdct_hil.bus.interfaces import load_node_config, open_bus
from brdct_hil.bus.measure import COMMAND_SIGNALS, MEASUREMENT_FRAMES, MeasurementBuilder, command_signals, sensor_set_time_s
from brdct_hil.bus.runlog import read_frames
from brdct_hil.softhil import run_softhil

Commands = list[tuple[float, ...]]


@dataclass
class Recorded:
    """The default shift as its run log holds it, split at each CTRL_CMD the service sent."""

    cycles: list[list[can.Message]]  # the frames the controller received before each CTRL_CMD
    commands: Commands  # that CTRL_CMD's command signals, decoded
    modes: list[int]
    runlog: Path


def _command(codec: BusCodec, msg: can.Message) -> tuple[tuple[float, ...], int]:
    return _decoded_command(codec, msg.data, msg.is_extended_id)


def _decoded_command(codec: BusCodec, payload: bytes | bytearray, extended: bool = False) -> tuple[tuple[float, ...], int]:
    """The command signals and the mode of a CTRL_CMD payload."""
    dec = codec.decode(codec.frame_id("CTRL_CMD"), payload, extended)
    assert dec.status.value == "ok", dec.status
    return tuple(dec.signals[s] for s in COMMAND_SIGNALS), int(dec.signals["CtrlMode"])


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory, codec: BusCodec) -> Recorded:
    out = tmp_path_factory.mktemp("same_commands")
    res = run_softhil(out_dir=out, plot=False)
    assert res.controller["end_reason"] == "supervisor stop"
    cmd_id = codec.frame_id("CTRL_CMD")
    cycles: list[list[can.Message]] = []
    commands: Commands = []
    modes: list[int] = []
    pending: list[can.Message] = []
    for msg in read_frames(res.files["runlog"]):
        if msg.is_rx:
            pending.append(msg)
        elif msg.arbitration_id == cmd_id:
            cmd, mode = _command(codec, msg)
            cycles.append(pending)
            commands.append(cmd)
            modes.append(mode)
            pending = []
    return Recorded(cycles, commands, modes, res.files["runlog"])


def _armed(rec: Recorded) -> list[int]:
    return [i for i, mode in enumerate(rec.modes) if mode == CtrlMode.LOCKSTEP]


def _commands_sent(codec: BusCodec, bus: can.BusABC) -> list[tuple[tuple[float, ...], int]]:
    cmd_id, out = codec.frame_id("CTRL_CMD"), []
    while (m := bus.recv(0.0)) is not None:
        if m.arbitration_id == cmd_id:
            out.append(_command(codec, m))
    return out


def run_service(rec: Recorded, codec: BusCodec, tmp_path: Path) -> Commands:
    node = load_node_config()
    node = replace(node, bus=replace(node.bus, channel=f"same-{uuid.uuid4()}"))
    buses = [open_bus(node.bus), open_bus(node.bus)]
    from brdct_hil.service import ControllerService

    svc = ControllerService(node, buses[0], tmp_path, codec=codec)
    got: list[tuple[tuple[float, ...], int]] = []
    try:
        svc.open()
        for frames in rec.cycles:
            for msg in frames:
                buses[1].send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=msg.is_extended_id))
            svc.poll()
            got += _commands_sent(codec, buses[1])
    finally:
        svc.close()  # the stop: its last (safe) command
        got += _commands_sent(codec, buses[1])
        for b in buses:
            b.shutdown()
    assert [mode for _, mode in got] == rec.modes  # it answered every cycle, armed when the service was
    return [cmd for cmd, _ in got]


def run_replay(rec: Recorded, codec: BusCodec, tmp_path: Path) -> Commands:
    assert cli.main(["replay", str(rec.runlog), "--out", str(tmp_path / "replay"), "--no-plots"]) == 0
    with open(tmp_path / "replay" / "rerun.csv", encoding="utf-8") as f:
        rows = [r for r in csv.DictReader(f) if r["compared"] == "1"]
    assert [int(r["cycle"]) for r in rows] == _armed(rec)  # the re-run stepped exactly the armed cycles
    by_cycle = {int(r["cycle"]): tuple(float(r[f"re_{s}"]) for s in COMMAND_SIGNALS) for r in rows}
    return [by_cycle.get(i, rec.commands[i]) for i in range(len(rec.commands))]


def run_offline(rec: Recorded, codec: BusCodec, tmp_path: Path) -> Commands:
    from brdct_hil.control.controller import ShiftController
    from brdct_hil.params import load_controller

    cfg = load_controller(load_node_config().controller)
    ctrl, builder = ShiftController(cfg), MeasurementBuilder.from_config(cfg)
    latest: dict[str, dict[str, float]] = {}
    out: Commands = []
    for k, frames in enumerate(rec.cycles):
        for msg in frames:
            dec = codec.decode(msg.arbitration_id, msg.data, msg.is_extended_id)
            latest[dec.name] = dec.signals
            builder.accept(dec.name, dec.signals)
            if dec.name == "SUPERVISOR_REQ" and int(dec.signals["ShiftRequest"]) == ShiftRequest.UPSHIFT_1_2:
                ctrl.request_shift()
        assert all(name in latest for name in SENSOR_SET)
        if rec.modes[k] != CtrlMode.LOCKSTEP:
            out.append(rec.commands[k])
            continue
        cmd = ctrl.step(builder.measurement({n: latest[n] for n in MEASUREMENT_FRAMES}, sensor_set_time_s(k, cfg.sample_time_s)))
        payload = codec.encode("CTRL_CMD", command_signals(cmd, CtrlMode.LOCKSTEP), 0)  # the DBC quantises, as on the bus
        out.append(_decoded_command(codec, payload, codec.is_extended("CTRL_CMD"))[0])
    return out


RUNNERS: dict[str, Callable[[Recorded, BusCodec, Path], Commands]] = {
    "service": run_service,
    "replay": run_replay,
    "offline": run_offline,
}


@pytest.mark.slow
@pytest.mark.parametrize("runner", list(RUNNERS))
def test_issue10_7_same_inputs_same_commands(recorded: Recorded, codec: BusCodec, tmp_path: Path, runner: str) -> None:
    assert len(_armed(recorded)) > 2000  # the default shift, armed from the first set to the supervisor's stop
    got = RUNNERS[runner](recorded, codec, tmp_path)
    assert len(got) == len(recorded.commands)
    first = next((i for i, (a, b) in enumerate(zip(got, recorded.commands)) if a != b), None)
    assert first is None, (runner, first, got[first], recorded.commands[first])
