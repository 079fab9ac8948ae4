"""Fixtures for the real-SocketCAN (vcan) test stage.

Every test under ``tests/vcan`` is marked ``vcan`` (each module sets ``pytestmark``, and
:func:`pytest_itemcollected` below adds the marker to any test that forgot), so the
normal run (``addopts = -m 'not vcan'``) deselects them.  Run them with::

    scripts/vcan-run python -m pytest -m vcan -q tests/vcan      # any machine (VM if needed)
    python -m pytest -m vcan tests/vcan                          # host that has vcan0 up

The autouse fixture :func:`require_vcan` makes each test **fail** (not skip) when the
SocketCAN interface is missing: a silent skip in CI would report green without having
touched a CAN socket.

Fixtures for the tests here, and for the soft-HIL scenarios to come
(``tests/vcan/test_softhil_*.py``):

``vcan_channel``   interface name (``$VCAN_IFACE``, default ``vcan0``), checked to exist
``can_bus``        factory: ``can_bus(**kw)`` -> a python-can ``socketcan`` bus on it,
                   shut down at test end
``vcan_out_dir``   folder for result files: ``$VCAN_RUN_OUT/<test name>`` when run
                   through scripts/vcan-run (readable on the host afterwards), else tmp_path
``vcan_slowdown``  factor to scale timeouts by: about 10 in a TCG VM (Python runs ~7x
                   slower there), 1 on native vcan
"""

from __future__ import annotations

import os
import re
import socket
from pathlib import Path

import pytest

# The VM emulates its CPU (TCG): numba's LLVM compile of the bench plant took minutes there (the
# in-process reference 30-70 s -> 293 s, the cangen flood scenario's start long enough to matter).
# Every vcan scenario runs lockstep, where the interpreted plant (the same source, bit-identical)
# costs nothing that matters; the nodes this stage starts inherit the setting. Set for this
# directory's tests only: at module level it leaked into the whole of stage 1, which imports this
# file while deselecting its tests (every in-process run there went interpreted).
@pytest.fixture(autouse=True, scope="session")
def _interpreted_kernels():  # type: ignore[no-untyped-def]
    before = os.environ.get("BRDCT_HIL_JIT")
    os.environ.setdefault("BRDCT_HIL_JIT", "0")
    yield
    if before is None:
        os.environ.pop("BRDCT_HIL_JIT", None)
    else:
        os.environ["BRDCT_HIL_JIT"] = before

VCAN_IFACE_DEFAULT = "vcan0"
_HERE = Path(__file__).resolve().parent


def pytest_itemcollected(item: pytest.Item) -> None:
    # Runs before deselection, so `-m 'not vcan'` drops these even without pytestmark.
    if _HERE in Path(str(item.path)).resolve().parents and item.get_closest_marker("vcan") is None:
        item.add_marker(pytest.mark.vcan)


def _iface_name() -> str:
    return os.environ.get("VCAN_IFACE", VCAN_IFACE_DEFAULT)


def vcan_problem(iface: str) -> str | None:
    """Why a SocketCAN test cannot run on ``iface``, or None if it can."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN (not Linux?)"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return (
            f"cannot open an AF_CAN socket ({exc}): this kernel has no CAN support; "
            "run the tests through scripts/vcan-run, which boots a VM with a CAN-capable kernel"
        )
    try:
        try:
            socket.if_nametoindex(iface)
        except OSError:
            return (
                f"CAN interface {iface!r} does not exist; create it with "
                f"`sudo modprobe vcan && sudo ip link add dev {iface} type vcan && "
                f"sudo ip link set up {iface}`, or run through scripts/vcan-run"
            )
        try:
            s.bind((iface,))
        except OSError as exc:
            return f"cannot bind an AF_CAN socket to {iface!r}: {exc}"
        flags_path = Path(f"/sys/class/net/{iface}/flags")
        if flags_path.exists() and not int(flags_path.read_text(), 16) & 0x1:  # IFF_UP
            return f"CAN interface {iface!r} is down; `sudo ip link set up {iface}`"
    finally:
        s.close()
    return None


@pytest.fixture(scope="session")
def vcan_channel() -> str:
    iface = _iface_name()
    problem = vcan_problem(iface)
    if problem:
        pytest.fail(f"vcan test needs a real SocketCAN interface: {problem}", pytrace=False)
    return iface


@pytest.fixture(autouse=True)
def require_vcan(vcan_channel: str) -> None:
    """Every test in tests/vcan needs the interface (fails, never skips, without it)."""


@pytest.fixture(scope="session")
def vcan_slowdown() -> float:
    if os.environ.get("VCAN_RUN_CONTEXT") == "vm" and os.environ.get("VCAN_RUN_VM_ACCEL") != "kvm":
        return 10.0
    return 1.0


@pytest.fixture
def can_bus(vcan_channel: str):
    """Factory for python-can socketcan buses on ``vcan_channel``; all shut down afterwards."""
    import can

    buses: list[can.BusABC] = []

    def make(**kwargs) -> can.BusABC:
        kwargs.setdefault("channel", vcan_channel)
        bus = can.Bus(interface="socketcan", **kwargs)
        buses.append(bus)
        return bus

    yield make
    for bus in buses:
        bus.shutdown()


@pytest.fixture
def vcan_out_dir(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    root = os.environ.get("VCAN_RUN_OUT")
    if not root:
        return tmp_path
    out = Path(root) / "tests" / re.sub(r"[^A-Za-z0-9_.-]+", "_", request.node.name)
    out.mkdir(parents=True, exist_ok=True)
    return out
