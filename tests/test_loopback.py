"""udp_multicast stays on this machine and on its own group (every bus the project opens).

The socket options are read back from the kernel; two groups on one port must not hear each
other (two datagram sockets, then two concurrent run + sim-ecu pairs); the two-process soft-HIL
must run in a network namespace with only ``lo``; and sending adds no packet to the other
interfaces' counters."""

from __future__ import annotations

import dataclasses
import os
import random
import socket
import subprocess
import sys
import threading
from pathlib import Path

import can
import pytest

from brdct_hil.bus.interfaces import BusConfig, load_node_config, open_bus
from brdct_hil.bus.loopback import IP_MULTICAST_ALL
from brdct_hil.bus.timing import StopFlag
from brdct_hil.errors import BusConfigError
from brdct_hil.replay import onto_bus

REPO = Path(__file__).resolve().parents[1]
_RND = random.SystemRandom()


def _group() -> str:
    return f"239.255.{_RND.randrange(1, 255)}.{_RND.randrange(1, 255)}"


def _port() -> int:
    return _RND.randrange(20000, 60000)


def _udp(group: str, port: int) -> BusConfig:
    return BusConfig(interface="udp_multicast", channel=group, options={"port": port})


def _options(bus: can.BusABC) -> dict[str, object]:
    """The kernel's view of the bus socket (a duplicate of its descriptor)."""
    s = socket.socket(fileno=os.dup(bus.fileno()))
    try:
        ip = socket.IPPROTO_IP
        got: dict[str, object] = {
            "if": socket.inet_ntoa(s.getsockopt(ip, socket.IP_MULTICAST_IF, 4)),
            "ttl": s.getsockopt(ip, socket.IP_MULTICAST_TTL),
            "loop": s.getsockopt(ip, socket.IP_MULTICAST_LOOP),
            "bound": s.getsockname(),
        }
        if sys.platform.startswith("linux"):
            got["all"] = s.getsockopt(ip, IP_MULTICAST_ALL)
        return got
    finally:
        s.close()


def test_udp_multicast_socket_is_pinned_to_loopback_ttl_0_own_group() -> None:
    """issue 9.4: IP_MULTICAST_IF 127.0.0.1, TTL 0, loop on, bound to the group, IP_MULTICAST_ALL 0."""
    group, port = _group(), _port()
    for bus in (open_bus(_udp(group, port)), onto_bus.open_bus(f"udp_multicast:{group}", port=port)):
        try:
            want: dict[str, object] = {"if": "127.0.0.1", "ttl": 0, "loop": 1, "bound": (group, port)}
            if sys.platform.startswith("linux"):
                want["all"] = 0
            assert _options(bus) == want
        finally:
            bus.shutdown()


def test_two_groups_on_one_port_do_not_hear_each_other() -> None:
    """issue 9.4: a frame on group A reaches A's other member and its own socket, never group B."""
    port, group_a = _port(), _group()
    group_b = group_a.rsplit(".", 1)[0] + f".{(int(group_a.rsplit('.', 1)[1]) % 254) + 1}"
    buses = {n: open_bus(_udp(g, port)) for n, g in (("a1", group_a), ("a2", group_a), ("b1", group_b), ("b2", group_b))}
    try:
        buses["a1"].send(can.Message(arbitration_id=0x110, data=b"A", is_extended_id=False))
        buses["b1"].send(can.Message(arbitration_id=0x111, data=b"B", is_extended_id=False))

        def drain(name: str) -> list[bytes]:
            got = []
            while (m := buses[name].recv(0.3)) is not None:
                got.append(bytes(m.data))
            return got

        assert {n: drain(n) for n in buses} == {"a1": [b"A"], "a2": [b"A"], "b1": [b"B"], "b2": [b"B"]}
    finally:
        for b in buses.values():
            b.shutdown()


@pytest.mark.parametrize(
    ("channel", "options", "why"),
    [
        ("ff15:7079:7468:6f6e:6465:6d6f:6d63:6173", {}, "not an IPv4 multicast group"),
        ("10.1.2.3", {}, "not an IPv4 multicast group"),
        ("239.255.1.2", {"hop_limit": 1}, "hop_limit 1: the bus stays on this machine"),
    ],
)
def test_udp_multicast_off_loopback_is_refused_in_one_line(channel: str, options: dict, why: str) -> None:
    with pytest.raises(BusConfigError) as err:
        open_bus(BusConfig(interface="udp_multicast", channel=channel, options={"port": _port(), **options}))
    assert why in str(err.value) and "\n" not in str(err.value)


def _tx_packets() -> dict[str, int]:
    root = Path("/sys/class/net")
    return {p.name: int((p / "statistics" / "tx_packets").read_text()) for p in root.iterdir() if p.name != "lo"}


@pytest.mark.skipif(not Path("/sys/class/net/lo/statistics/tx_packets").exists(), reason="needs Linux /sys/class/net counters")
def test_udp_multicast_sends_nothing_off_the_machine() -> None:
    """issue 9.4: 3000 frames add (about) nothing to any non-loopback interface's tx counter
    (python-can's own socket put every one of them on eth0). Other traffic of the host in the same
    fraction of a second is allowed for, far below the 3000."""
    n = 3000
    bus = open_bus(_udp(_group(), _port()))
    try:
        lo0, before = int(Path("/sys/class/net/lo/statistics/tx_packets").read_text()), _tx_packets()
        for i in range(n):
            bus.send(can.Message(arbitration_id=0x100, data=i.to_bytes(2, "little"), is_extended_id=False))
        lo1, after = int(Path("/sys/class/net/lo/statistics/tx_packets").read_text()), _tx_packets()
    finally:
        bus.shutdown()
    grew = {name: after[name] - before[name] for name in before if name in after}
    assert lo1 - lo0 >= n  # they went over loopback
    assert all(d < n // 10 for d in grew.values()), grew


def _softhil_node(group: str, port: int):  # type: ignore[no-untyped-def]
    from brdct_hil.softhil import _prepare

    node, _ = _prepare(load_node_config(), "udp_multicast", "lockstep", None)
    return dataclasses.replace(node, bus=dataclasses.replace(node.bus, channel=group, options={"port": port}))


def _counter_errors(rx_stats: dict) -> int:
    return sum(m["bad_counter"] + m["bad_crc"] for m in rx_stats["messages"].values()) + sum(rx_stats["unknown_ids"].values())


@pytest.mark.slow
def test_two_concurrent_softhil_pairs_on_one_port_stay_clean(tmp_path: Path) -> None:
    """issue 9.4: two run + sim-ecu pairs (four processes) on 239.74.163.2 and .3 with one port:
    no counter, CRC or unknown-ID error on either side, both shifts complete."""
    from brdct_hil.softhil import _run_processes

    port = _port()
    results: dict[str, object] = {}

    def pair(group: str) -> None:
        out = tmp_path / group
        out.mkdir()
        try:
            results[group] = _run_processes(_softhil_node(group, port), out, StopFlag(), 180.0)
        except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
            results[group] = exc

    threads = [threading.Thread(target=pair, args=(g,)) for g in ("239.74.163.2", "239.74.163.3")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=240.0)
    for group, res in results.items():
        assert isinstance(res, tuple), f"{group}: {res!r}"
        ctrl, ecu, _timing = res
        assert _counter_errors(ctrl["rx_stats"]) == 0 and _counter_errors(ecu["rx_stats"]) == 0, (group, ctrl["rx_stats"], ecu["rx_stats"])
        assert ctrl["cycles"] == ecu["cycles"] == 2600 and ctrl["end_reason"] == "supervisor stop", (group, ctrl)
        assert ecu["state"] == "normal" and ecu["end_reason"] == "scenario complete", (group, ecu)
        assert ctrl.get("failure") is None and ecu.get("failure") is None, group
    assert len(results) == 2


def _unshare_works() -> bool:
    try:
        return subprocess.run(["unshare", "-n", "true"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.mark.slow
@pytest.mark.skipif(not _unshare_works(), reason="`unshare -n` (a network namespace) is not permitted here")
def test_two_process_softhil_runs_in_a_namespace_with_only_lo(tmp_path: Path) -> None:
    """issue 9.4: with no route off the machine (a fresh network namespace, only ``lo`` up) the
    two-process soft-HIL still runs: its traffic never needed another interface."""
    out = tmp_path / "ns"
    script = f"ip link set lo up && exec {sys.executable} -m brdct_hil softhil --interface udp_multicast --no-plot --out {out}"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    res = subprocess.run(["unshare", "-n", "sh", "-c", script], capture_output=True, text=True, timeout=240, cwd=REPO, env=env)
    assert res.returncode == 0, res.stderr
    assert (out / "metrics.json").is_file() and (out / "trace.csv").is_file()
