"""Node config loading and python-can bus construction: bad inputs give one clear line, never a traceback."""

from __future__ import annotations

import subprocess
import sys
import uuid
from pathlib import Path

import can
import pytest
import yaml

from brdct_hil.bus.interfaces import (
    BusConfig,
    EchoFilter,
    load_node_config,
    node_config_to_mapping,
    open_bus,
)
from brdct_hil.errors import BusConfigError, ConfigError, DbcError
from brdct_hil.params import CONFIG_DIR

REPO = Path(__file__).resolve().parents[1]


def _write(tmp_path: Path, data: dict, name: str = "node.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return p


def _softhil_dict() -> dict:
    return yaml.safe_load((CONFIG_DIR / "softhil.yaml").read_text())


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "brdct_hil", *args], capture_output=True, text=True, timeout=timeout, cwd=REPO)


# -- config ---------------------------------------------------------------------------------


def test_shipped_configs_load_with_resolved_paths() -> None:
    soft = load_node_config()
    assert soft.bus.interface == "virtual" and soft.timing.mode == "lockstep"
    assert Path(soft.controller).is_file() and Path(soft.plant).is_file()
    assert soft.runlog.format == "blf" and soft.dbc is None
    bench = load_node_config(CONFIG_DIR / "bench.yaml")
    assert (bench.bus.interface, bench.bus.channel, bench.bus.bitrate) == ("socketcan", "can0", 1_000_000)
    assert bench.timing.mode == "realtime" and bench.rx.timeout_factor == 3.0
    assert bench.service.exit_on_stop is False and bench.ecu.supervisor is False


def test_round_trip_of_the_resolved_mapping(tmp_path: Path) -> None:
    cfg = load_node_config()
    again = load_node_config(_write(tmp_path, node_config_to_mapping(cfg)))
    assert again.controller == cfg.controller and again.bus == cfg.bus and again.ecu == cfg.ecu


@pytest.mark.parametrize(
    ("mutate", "expect"),
    [
        (lambda d: d["bus"].update(bitrat=500000), "bus.bitrat: unknown key"),
        (lambda d: d.pop("timing"), "timing: missing key"),
        (lambda d: d["timing"].update(mode="fast"), "timing.mode: must be one of realtime, lockstep"),
        (lambda d: d["bus"].update(bitrate="1M"), "bus.bitrate: expected an integer"),
        (lambda d: d["runlog"].update(format="pcap"), "runlog.format: must be one of blf, asc, log"),
        (lambda d: d["bus"].update(options=[1, 2]), "bus.options: expected a mapping"),
        (lambda d: d["bus"].update(options={"channel": "x"}), "bus.options.channel: set it as bus.channel"),
        (lambda d: d.update(law="pid"), "law: must be one of proposed, matched, conventional, none"),
        (lambda d: d["timeouts"].update(start_s=0), "timeouts.start_s: must be > 0"),
        # a review's values that were accepted: a run of no cycle, a window that never fills, hidden log files
        (lambda d: d["service"].update(max_duration_s=-1), "service.max_duration_s: must lie within [0.001, 1e+06]"),
        (lambda d: d["service"].update(max_duration_s=0), "service.max_duration_s: must lie within [0.001, 1e+06]"),
        (lambda d: d["rx"].update(bad_counter_limit=10**9), "rx.bad_counter_limit: must be within 1..1000"),
        (lambda d: d["runlog"].update(name=".."), "runlog.name: must be a plain file name"),
        (lambda d: d["runlog"].update(name="a\\b"), "runlog.name: must be a plain file name"),
    ],
)
def test_config_errors_name_file_and_key(tmp_path: Path, mutate, expect: str) -> None:
    data = _softhil_dict()
    mutate(data)
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError) as err:
        load_node_config(path)
    text = str(err.value)
    assert str(path) in text and expect in text and "\n" not in text


def test_bad_yaml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("bus: [\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="YAML syntax error"):
        load_node_config(bad)
    with pytest.raises(ConfigError, match="file not found"):
        load_node_config(tmp_path / "nope.yaml")


# -- buses ----------------------------------------------------------------------------------


def test_unknown_interface_is_one_line() -> None:
    with pytest.raises(BusConfigError) as err:
        open_bus(BusConfig(interface="nosuchcan", channel="x"))
    assert "unknown CAN interface 'nosuchcan'" in str(err.value) and "virtual" in str(err.value)


@pytest.mark.parametrize(
    "cfg",
    [
        BusConfig(interface="socketcan", channel="nosuchcan7"),  # no such device (or no AF_CAN in this kernel)
        BusConfig(interface="udp_multicast", channel="not-a-group"),
        BusConfig(interface="udp_multicast", channel="239.255.1.1", receive_own_messages=True),
    ],
)
def test_unopenable_channel_is_one_line(cfg: BusConfig) -> None:
    with pytest.raises(BusConfigError) as err:
        open_bus(cfg)
    text = str(err.value)
    assert text.startswith(f"cannot open {cfg.interface} channel {cfg.channel!r}: ") and "\n" not in text


def test_virtual_bus_opens_with_options() -> None:
    bus = open_bus(BusConfig(interface="virtual", channel=f"t-{uuid.uuid4()}", options={"preserve_timestamps": True}))
    try:
        assert isinstance(bus, can.BusABC)
    finally:
        bus.shutdown()


def test_echo_filter_on_udp_multicast() -> None:
    cfg = BusConfig(interface="udp_multicast", channel="239.255.77.9", options={"port": 47000 + uuid.uuid4().int % 9000})
    a, b = open_bus(cfg), open_bus(cfg)
    try:
        echo = EchoFilter(active=True)
        mine = can.Message(arbitration_id=0x100, data=b"\x01\x02", is_extended_id=False)
        a.send(mine)
        echo.sent(mine)
        b.send(can.Message(arbitration_id=0x110, data=b"\x03", is_extended_id=False))
        got = [a.recv(1.0), a.recv(1.0)]
        flags = {m.arbitration_id: echo.is_echo(m) for m in got if m is not None}
        assert flags == {0x100: True, 0x110: False}  # udp loops our own datagram back; the filter drops it
        assert not EchoFilter(active=False).is_echo(got[0])  # virtual/socketcan without own messages
    finally:
        a.shutdown()
        b.shutdown()


# -- the CLI: exit 2, one line ----------------------------------------------------------------


def _node_file(tmp_path: Path, **changes) -> Path:
    data = _softhil_dict()
    for dotted, value in changes.items():
        *head, last = dotted.split("__")
        d = data
        for h in head:
            d = d[h]
        d[last] = value
    data["controller"] = str(CONFIG_DIR / "controller.yaml")
    data["plant"] = str(CONFIG_DIR / "plant.yaml")
    data["safety"] = str(CONFIG_DIR / "safety.yaml")
    return _write(tmp_path, data)


@pytest.mark.parametrize("command", ["run", "sim-ecu"])
def test_cli_unknown_interface_exit_2_one_line(tmp_path: Path, command: str) -> None:
    res = _cli(command, "--config", str(_node_file(tmp_path, bus__interface="nosuchcan")), "--out", str(tmp_path / "o"))
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown CAN interface 'nosuchcan'" in lines[0] and "Traceback" not in res.stderr


def test_cli_config_key_error_exit_2(tmp_path: Path) -> None:
    res = _cli("run", "--config", str(_node_file(tmp_path, timing__mod="x")))
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and "timing.mod: unknown key" in res.stderr


def test_cli_dbc_missing_frame_exit_2(tmp_path: Path) -> None:
    from brdct_hil.bus.codec import default_dbc_path

    text = default_dbc_path().read_text()
    start = text.index("BO_ 400 CTRL_STATUS")
    end = text.index("\n\n", start)
    text = text[:start] + text[end + 2 :]
    kept = [ln for ln in text.splitlines(keepends=True) if not any(t in ln for t in ("BO_ 400 ", "SG_ 400 ", "VAL_ 400 "))]
    broken = tmp_path / "broken.dbc"
    broken.write_text("".join(kept), encoding="utf-8")
    for command in ("run", "sim-ecu"):
        res = _cli(command, "--config", str(_node_file(tmp_path, dbc=str(broken))), "--out", str(tmp_path / "o"))
        assert res.returncode == 2, res.stderr
        line = res.stderr.strip()
        assert "\n" not in line and "Traceback" not in line
        assert "broken.dbc" in line and "CTRL_STATUS" in line, line


def test_dbc_missing_signal_is_one_line(tmp_path: Path) -> None:
    from brdct_hil.bus.codec import BusCodec, default_dbc_path

    text = default_dbc_path().read_text().replace(' SG_ DriveTorque : 16|16@1- (0.05,0) [-1600|1600] "N*m" CTRL\n', "")
    p = tmp_path / "nosig.dbc"
    p.write_text(text.replace('CM_ SG_ 274 DriveTorque', 'CM_ BO_ 274'), encoding="utf-8")
    with pytest.raises(DbcError) as err:
        BusCodec(p)
    assert "lacks signal DriveTorque" in str(err.value)


def test_cli_bus_load_above_limit_refused(tmp_path: Path) -> None:
    res = _cli("run", "--config", str(_node_file(tmp_path, bus__bitrate=250000)), "--out", str(tmp_path / "o"))
    assert res.returncode == 2
    assert "exceeds limit 60.0 % at 250000 bit/s" in res.stderr and res.stderr.count("\n") == 1
