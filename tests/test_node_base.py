"""The node base (``brdct_hil.bus.node``): one lifecycle, one realtime loop, one TX encoder for both nodes.

The controller service and the bench ECU keep only their own behaviour; both are built with an
open bus (their configs are loaded and checked by ``setup`` before the bus opens), and the E2E
counters of the frames a node sends are owned by its :class:`~brdct_hil.bus.node.FrameEncoder`.
"""

from __future__ import annotations

import uuid
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import can
import pytest
import yaml

from brdct_hil import run_cli
from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.e2e import counter_of
from brdct_hil.bus.interfaces import load_node_config, node_config_to_mapping, open_bus
from brdct_hil.bus.node import BusNode
from brdct_hil.errors import UserError
from brdct_hil.service import ControllerService
from sim_ecu import cli as ecu_cli
from sim_ecu.ecu import BenchEcu


def _node(**timing: object):  # type: ignore[no-untyped-def]
    node = load_node_config()
    return replace(node, bus=replace(node.bus, channel=f"nb-{uuid.uuid4()}"), timeouts=replace(node.timeouts, start_s=0.3),
                   timing=replace(node.timing, **timing))  # fmt: skip


def _config(tmp_path: Path, **timing: object) -> Path:
    path = tmp_path / "node.yaml"
    path.write_text(yaml.safe_dump(node_config_to_mapping(_node(**timing)), sort_keys=False), encoding="utf-8")
    return path


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(0.05)) is not None:
        out.append(msg)
    return out


@pytest.mark.parametrize("front", ["run", "sim-ecu"])
def test_issue10_fronts_build_their_node_with_the_open_bus(monkeypatch, tmp_path: Path, front: str) -> None:  # type: ignore[no-untyped-def]
    """No node is built with ``bus=None`` and patched afterwards: the bus it is built with is the one opened."""
    built: list[object] = []
    opened: list[can.BusABC] = []
    init = BusNode.__init__

    def spy_init(self, node, bus, *a, **kw):  # type: ignore[no-untyped-def]
        built.append(bus)
        init(self, node, bus, *a, **kw)

    def spy_open(cfg, reads=None):  # type: ignore[no-untyped-def]
        bus = open_bus(cfg, reads)
        opened.append(bus)
        return bus

    monkeypatch.setattr(BusNode, "__init__", spy_init)
    monkeypatch.setattr(run_cli if front == "run" else ecu_cli, "open_bus", spy_open)
    cfg = _config(tmp_path)
    with pytest.raises(UserError, match="within 0.3 s"):  # no peer on this bus: the start time-out
        if front == "run":
            run_cli.run_service(cfg, tmp_path / "out")
        else:
            ecu_cli.run_ecu(cfg, tmp_path / "out")
    assert len(opened) == 1 and built == opened  # built once, with the bus that was opened


@pytest.mark.parametrize("front", ["run", "sim-ecu"])
def test_issue10_setup_refuses_before_the_bus_opens(monkeypatch, tmp_path: Path, front: str) -> None:  # type: ignore[no-untyped-def]
    def no_bus(*_a, **_kw):  # type: ignore[no-untyped-def]
        raise AssertionError("the bus was opened before the configuration was checked")

    monkeypatch.setattr(run_cli if front == "run" else ecu_cli, "open_bus", no_bus)
    cfg = _config(tmp_path, busload_limit_percent=1.0)
    with pytest.raises(UserError, match="bus load"):
        if front == "run":
            run_cli.run_service(cfg, tmp_path / "out")
        else:
            ecu_cli.run_ecu(cfg, tmp_path / "out")


@contextmanager
def _two_ends(node):  # type: ignore[no-untyped-def]
    """A node's bus and a peer on the same channel, shut down afterwards."""
    bus, peer = open_bus(node.bus), open_bus(node.bus)
    try:
        yield bus, peer
    finally:
        bus.shutdown()
        peer.shutdown()


def test_issue10_service_tx_counters_are_its_encoders(tmp_path: Path, ctrl_cfg) -> None:  # type: ignore[no-untyped-def]
    node, codec = _node(mode="realtime"), BusCodec.default()
    with _two_ends(node) as (bus, peer), ControllerService(node, bus, tmp_path, ctrl_cfg=ctrl_cfg, codec=codec) as svc:
        for k in range(21):
            svc.transmit(k, svc.safe_command())
        got = [codec.decode_message(m) for m in _drain(peer)]
        assert svc.encoder.counters == {"CTRL_CMD": counter_of(21), "CTRL_STATUS": 3}
    assert [d.counter for d in got if d.name == "CTRL_CMD"] == [counter_of(k) for k in range(21)]
    assert [d.counter for d in got if d.name == "CTRL_STATUS"] == [0, 1, 2]


def test_issue10_bench_tx_counters_are_its_encoders(tmp_path: Path, plant_cfg) -> None:  # type: ignore[no-untyped-def]
    node, codec = _node(mode="realtime"), BusCodec.default()
    with _two_ends(node) as (bus, peer), BenchEcu(node, bus, tmp_path, plant_cfg=plant_cfg, codec=codec) as ecu:
        for k in range(12):
            ecu.publish(k, k * ecu.period)
        got = [codec.decode_message(m) for m in _drain(peer)]
        assert ecu.encoder.counters["BENCH_SPEED"] == 12 and ecu.encoder.counters["BENCH_STATUS"] == 2
    assert [d.counter for d in got if d.name == "BENCH_TORQUE"] == [counter_of(k) for k in range(12)]
    assert [d.counter for d in got if d.name == "BENCH_STATUS"] == [0, 1]


@pytest.mark.parametrize("cls", [ControllerService, BenchEcu])
def test_issue10_lifecycle_and_realtime_loop_are_the_bases(cls: type) -> None:
    for name in ("open", "close", "__enter__", "__exit__", "_run_lockstep", "_run_realtime", "_accept", "_sent", "realtime_check"):
        assert getattr(cls, name) is getattr(BusNode, name), f"{cls.__name__}.{name} is its own copy"


@pytest.mark.parametrize("kind", ["service", "bench"])
def test_issue10_open_and_close_once_each(tmp_path: Path, ctrl_cfg, plant_cfg, kind: str) -> None:  # type: ignore[no-untyped-def]
    node = _node()
    bus = open_bus(node.bus)
    try:
        n = (ControllerService(node, bus, tmp_path, ctrl_cfg=ctrl_cfg) if kind == "service"
             else BenchEcu(node, bus, tmp_path, plant_cfg=plant_cfg))  # fmt: skip
        n.close()  # never opened: nothing written
        stats = tmp_path / ("rx_stats.json" if kind == "service" else "ecu_rx_stats.json")
        assert not stats.exists()
        with n as same:
            assert same is n
            n.open()  # a second open keeps the files it opened
        assert stats.exists()
        stats.unlink()
        n.close()  # closed once already: nothing written again
        assert not stats.exists()
    finally:
        bus.shutdown()


def test_issue10_one_setup_builds_independent_nodes(tmp_path: Path, ctrl_cfg, plant_cfg) -> None:  # type: ignore[no-untyped-def]
    """A setup is configuration only: every node built from it has its own core / plant state."""
    node = _node()
    svc_setup, ecu_setup = ControllerService.setup(node, ctrl_cfg=ctrl_cfg), BenchEcu.setup(node, plant_cfg=plant_cfg)
    with _two_ends(node) as (bus, peer):
        s1, s2 = (ControllerService(node, bus, tmp_path / f"s{i}", setup=svc_setup) for i in (1, 2))
        e1, e2 = (BenchEcu(node, peer, tmp_path / f"e{i}", setup=ecu_setup) for i in (1, 2))
        assert s1.ctrl is not s2.ctrl and s1.safety is not s2.safety and s1.encoder is not s2.encoder
        assert e1.plant is not e2.plant and e1.encoder is not e2.encoder
        e1.integrate(e1.safe_cmd)
        assert e1.plant.truth() != e2.plant.truth()  # one plant advanced, the other still at its preload
