"""Bus node configuration (YAML) and python-can bus construction from it.

One schema serves both nodes: the controller service (``brdct-hil run``) and the virtual
bench ECU (``brdct-hil sim-ecu``) read the same file, each the sections it needs, so a
soft-HIL pair can share one config. See ``config/softhil.yaml`` (every key commented) and
``config/bench.yaml`` (real bench: socketcan ``can0``, realtime).

Loading goes through :mod:`brdct_hil.params` (frozen dataclasses + :func:`~brdct_hil.params.from_mapping`):
an unknown, missing or mistyped key is one :class:`~brdct_hil.errors.ConfigError` naming the
file and the dotted key. ``bus.options`` (any further python-can keyword arguments, e.g.
``port`` for ``udp_multicast`` or ``fd`` for socketcan) is checked here because its keys are
free. Paths (``dbc``, ``controller``, ``plant``) are relative to the config file's folder.

:func:`open_bus` builds the python-can bus (through :func:`make_bus`, which every bus the project
opens goes through: ``udp_multicast`` stays on loopback and on its own group, see
:mod:`brdct_hil.bus.loopback`). An interface python-can does not know, a driver
that is not installed, or a channel that cannot be opened is one :class:`BusConfigError`
naming the interface and channel (never a traceback).

:class:`EchoFilter` recognises a node's own frames coming back: python-can marks a
``receive_own_messages`` echo with ``is_rx=False``; ``udp_multicast`` loops every datagram
back to its sender with ``is_rx=True``, so there the filter matches the echo against the
frames sent.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path, PurePath
from typing import Any

import can

from brdct_hil.errors import PLAIN_NAME_RULE, BusConfigError, ConfigError, plain_name_ok, shown
from brdct_hil.bus.realtime_config import RealtimeConfig
from brdct_hil.params import CONFIG_DIR, LAWS, from_mapping, read_yaml, spec

__all__ = [
    "MODES",
    "TRIGGERS",
    "RUNLOG_FORMATS",
    "BusConfig",
    "EchoFilter",
    "EcuOptions",
    "NodeConfig",
    "RunLogConfig",
    "RxOptions",
    "ServiceOptions",
    "TimeoutConfig",
    "TimingConfig",
    "bus_label",
    "echoes_own_frames",
    "load_node_config",
    "make_bus",
    "open_bus",
]

MODES = ("realtime", "lockstep")
TRIGGERS = ("deadline", "sensor_set")
RUNLOG_FORMATS = ("blf", "asc", "log")
_RESERVED_OPTIONS = frozenset({"interface", "bustype", "channel", "bitrate", "receive_own_messages", "receive_buffer_bytes", "kernel_filters"})


@dataclass(frozen=True)
class BusConfig:
    """The python-can bus: ``can.Bus(interface=, channel=, bitrate=, receive_own_messages=, **options)``."""

    interface: str
    channel: str
    bitrate: int = 1_000_000
    receive_own_messages: bool = False
    options: Mapping[str, Any] = field(default_factory=dict)  # filled by load_node_config
    receive_buffer_bytes: int = 4 * 1024 * 1024  # socket receive buffer (socketcan, udp_multicast); overflow is reported
    kernel_filters: bool = True  # socketcan: the kernel passes only the frames this node reads (can_filters)

    def check(self) -> list[tuple[str, str]]:
        errors = []
        if self.bitrate <= 0:
            errors.append(("bitrate", f"must be > 0 bit/s, got {self.bitrate}"))
        if not self.channel:
            errors.append(("channel", "must not be empty"))
        if not 0 <= self.receive_buffer_bytes <= 1 << 30:
            errors.append(("receive_buffer_bytes", "must be within 0..1 GiB (0: the kernel default)"))
        return errors


@dataclass(frozen=True)
class TimingConfig:
    """``realtime``: absolute-deadline ticks at the controller period; ``lockstep``: one step
    per sensor set / command round trip (deterministic)."""

    mode: str
    busload_limit_percent: float = 60.0  # start-up check of the DBC's cyclic load at bus.bitrate
    # realtime controller: ``deadline`` = a cycle per tick of its own 1 ms grid; ``sensor_set`` = a cycle as soon as
    # every sensor-set frame arrived with a new counter (lowest rx->tx latency), a deadline cycle (last values held,
    # bounded by the safety layer) when the set is not complete ``fallback_s`` after one period
    trigger: str = "deadline"
    fallback_s: float = 0.0005
    # realtime controller: the loop runs this long before the first arming (its cold first cycles run late, and
    # inputs they judge fresh are stale a few ms later; measured 2 of 6 two-process starts tripped without it)
    arm_settle_s: float = 0.1

    def check(self) -> list[tuple[str, str]]:
        errors = []
        if self.mode not in MODES:
            errors.append(("mode", f"must be one of {', '.join(MODES)}, got {shown(self.mode)}"))
        if self.trigger not in TRIGGERS:
            errors.append(("trigger", f"must be one of {', '.join(TRIGGERS)}, got {shown(self.trigger)}"))
        if not 0.0 <= self.fallback_s <= 0.1:
            errors.append(("fallback_s", "must be within 0..0.1 s"))
        if not 0.0 <= self.arm_settle_s <= 10.0:
            errors.append(("arm_settle_s", "must be within 0..10 s"))
        if not 0.0 < self.busload_limit_percent <= 100.0:
            errors.append(("busload_limit_percent", "must be within (0, 100]"))
        return errors


@dataclass(frozen=True)
class RunLogConfig:
    enabled: bool = True
    format: str = "blf"  # blf (can.BLFWriter) | asc (can.ASCWriter) | log (candump -L, can.CanutilsLogWriter)
    decoded_csv: bool = True  # one row per frame: time, direction, frame, signals
    name: str = "runlog"  # file stem inside the output folder
    writer_queue: int = 32768  # realtime: records (frames, trace rows) waiting for the writer thread; beyond: dropped, counted

    def check(self) -> list[tuple[str, str]]:
        errors = []
        if not 64 <= self.writer_queue <= 4_000_000:
            errors.append(("writer_queue", "must be within 64..4000000 records"))
        if self.format not in RUNLOG_FORMATS:
            errors.append(("format", f"must be one of {', '.join(RUNLOG_FORMATS)}, got {shown(self.format)}"))
        # (a review: ".." was accepted and wrote the hidden files "...blf" and ".._decoded.csv")
        if not plain_name_ok(self.name):
            errors.append(("name", f"must be {PLAIN_NAME_RULE} (the run log's file stem)"))
        return errors


@dataclass(frozen=True)
class TimeoutConfig:
    start_s: float = spec("positive", default=10.0, within=(0.0, 3600.0), why="an hour covers a booting VM or bench")  # wait this long for the other node (first frames / heartbeat)
    lockstep_reply_s: float = spec("positive", default=2.0, within=(0.0, 600.0), why="a reply takes about 1 ms, 13 ms in a VM")  # lockstep: wait this long for the reply of cycle k
    idle_s: float = spec("positive", default=2.0, within=(0.0, 3600.0), why="a silent bench is noticed within an hour at the latest")  # controller: end with an error when the bench is silent this long
    end_grace_s: float = spec("nonneg", default=0.05, within=(0.0, 10.0), why="a few frames after the stop request")  # ECU realtime: keep publishing this long after the stop request

    def check(self) -> list[tuple[str, str]]:
        return [(k, "must be > 0") for k in ("start_s", "lockstep_reply_s", "idle_s") if not getattr(self, k) > 0]


@dataclass(frozen=True)
class RxOptions:
    """E2E and freshness (:class:`~brdct_hil.bus.freshness.RxMonitor`) of a node's inputs: the
    controller's sensor frames (its safety layer's RX checks) and the bench ECU's CTRL_CMD. The
    only home of these thresholds (the safety file holds the rest of the receive stage)."""

    timeout_factor: float = spec(default=3.0, within=(1.0, 10.0), why="stale after a few periods; 10 cycle times is 10 ms for the sensor set, 1 s for SUPERVISOR_REQ")  # stale after this many cycle times
    max_delta_counter: int = 2  # largest counter jump still accepted
    bad_counter_limit: int = 5  # leaky-window level that invalidates a message

    def check(self) -> list[tuple[str, str]]:
        errors = []
        if not self.timeout_factor >= 1.0:
            errors.append(("timeout_factor", "must be >= 1 (a timeout below one cycle time is always stale)"))
        if not 1 <= self.max_delta_counter <= 14:
            errors.append(("max_delta_counter", "must be within 1..14 (4-bit counter: a repeat must stay distinguishable)"))
        if not 1 <= self.bad_counter_limit <= 1000:  # (a review: 1e9 was accepted: a window that never fills)
            errors.append(("bad_counter_limit", "must be within 1..1000 (bad frames of the leaky window that invalidate a message)"))
        return errors


@dataclass(frozen=True)
class ServiceOptions:
    """The controller service (``brdct-hil run``)."""

    exit_on_stop: bool = True  # a supervisor stop request (after run) ends the service (exit 0)
    max_duration_s: float | None = spec(default=None, within=(1e-3, 1e6), why="a run of at least one cycle")  # end after this long (lockstep: simulated time); null = no limit
    trace: bool = True  # write ctrl_trace.csv (the controller's view per cycle)


@dataclass(frozen=True)
class EcuOptions:
    """The virtual bench ECU (``brdct-hil sim-ecu``)."""

    supervisor: bool = True  # also play the test supervisor: mode run + shift request, stop at the end
    shift_request_at_s: float = spec(default=0.0, within=(0.0, 60.0), why="within the scenario (plant.duration_s <= 60 s)")  # plant time of the shift request (the shift starts at 300 rpm)
    duration_s: float | None = spec(default=None, within=(1e-3, 60.0), why="one shift scenario takes about 2.6 s; 60 s bounds a run")  # scenario length; null = plant.duration_s
    safe_force_n: float = spec(default=0.0, within=(-1000.0, 3000.0), why="the DBC range of CTRL_CMD.Act1ForceCmd")  # actuator force of the bench's own safe state (open)
    # The bench's operating point before the controller takes over (first gear, clutch 1
    # clamped, source torque on): it should equal the controller's first-gear command
    # (config/controller.yaml shift.t_ps_nm, clamp_force_n, open_force_n) for a bumpless start.
    preload_t_ps_nm: float = spec(default=17.0, within=(-300.0, 300.0), why="the DBC range of CTRL_CMD.PmsmTorqueCmd")
    preload_force1_n: float = spec(default=250.0, within=(-1000.0, 3000.0), why="the DBC range of CTRL_CMD.Act1ForceCmd")
    preload_force2_n: float = spec(default=0.0, within=(-1000.0, 3000.0), why="the DBC range of CTRL_CMD.Act2ForceCmd")
    runlog: bool = False  # the ECU also writes its own run log (ecu_<runlog.name>.*)


@dataclass(frozen=True)
class NodeConfig:
    """A bus node: bus, timing, contract, core configs, run log, timeouts, realtime set-up."""

    bus: BusConfig
    timing: TimingConfig
    dbc: str | None = None  # null = the shipped dbc/brdct_bench.dbc
    controller: str = "controller.yaml"  # controller nominal config (relative to this file)
    plant: str = "plant.yaml"  # plant truth for the virtual bench ECU
    safety: str | None = None  # safety-layer parameters of the controller; null = the shipped safety.yaml
    law: str | None = None  # override the controller config's law
    out_dir: str = "out/run"  # output folder (relative to the working directory); --out overrides
    runlog: RunLogConfig = field(default_factory=RunLogConfig)
    timeouts: TimeoutConfig = field(default_factory=TimeoutConfig)
    rx: RxOptions = field(default_factory=RxOptions)
    service: ServiceOptions = field(default_factory=ServiceOptions)
    ecu: EcuOptions = field(default_factory=EcuOptions)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)  # process set-up (scheduling, CPUs, mlockall, GC)
    source: str = "<mapping>"  # the file it came from (set by the loader, not a YAML key)

    def check(self) -> list[tuple[str, str]]:
        if self.law is not None and self.law not in LAWS:
            return [("law", f"must be one of {', '.join(LAWS)}, got {shown(self.law)}")]
        return []

    def path(self, key: str) -> Path | None:
        """``dbc``/``controller``/``plant``/``safety`` as a path (already resolved by the loader)."""
        value = getattr(self, key)
        return None if value is None else Path(value)


def _check_options(options: Any, source: str) -> dict[str, Any]:
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ConfigError(f"{source}: bus.options: expected a mapping of python-can keyword arguments, got {type(options).__name__}")
    out: dict[str, Any] = {}
    for key, value in options.items():
        if not isinstance(key, str) or not key.isidentifier():
            raise ConfigError(f"{source}: bus.options.{key}: not a keyword argument name")
        if key in _RESERVED_OPTIONS:
            raise ConfigError(f"{source}: bus.options.{key}: set it as bus.{key}, not under options")
        if not isinstance(value, (str, int, float, bool, list)) and value is not None:
            raise ConfigError(f"{source}: bus.options.{key}: expected a scalar or a list, got {type(value).__name__}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{source}: bus.options.{key}: must be finite")
        out[key] = value
    return out


def node_config_from_mapping(data: Any, source: str, base_dir: Path) -> NodeConfig:
    """Build a :class:`NodeConfig` from a parsed YAML mapping (paths relative to ``base_dir``)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: top level must be a mapping, got {type(data).__name__}")
    data = dict(data)
    options: dict[str, Any] = {}
    if isinstance(data.get("bus"), Mapping):
        bus = dict(data["bus"])
        options = _check_options(bus.pop("options", None), source)
        data["bus"] = bus
    if "source" in data:
        raise ConfigError(f"{source}: source: unknown key")
    cfg = from_mapping(NodeConfig, data, source)

    def resolve(value: str | None) -> str | None:
        if value is None:
            return None
        p = Path(value).expanduser()
        return str(p if p.is_absolute() else (base_dir / p).resolve())

    return replace(
        cfg,
        bus=replace(cfg.bus, options=options),
        dbc=resolve(cfg.dbc),
        controller=resolve(cfg.controller),  # type: ignore[arg-type]
        plant=resolve(cfg.plant),  # type: ignore[arg-type]
        safety=resolve(cfg.safety),
        source=source,
    )


def load_node_config(path: str | Path | None = None) -> NodeConfig:
    """Load a node config (default ``config/softhil.yaml``); one ConfigError per bad file."""
    p = Path(path) if path is not None else CONFIG_DIR / "softhil.yaml"
    return node_config_from_mapping(read_yaml(p), str(p), p.resolve().parent)


def node_config_to_mapping(cfg: NodeConfig) -> dict[str, Any]:
    """Plain mapping (YAML-ready) of ``cfg`` with its resolved absolute paths."""
    import dataclasses

    out = dataclasses.asdict(cfg)
    out.pop("source", None)
    out["bus"]["options"] = dict(cfg.bus.options)
    for key, value in out.items():  # a config built in code may hold Path objects (YAML has no type for them)
        if isinstance(value, PurePath):
            out[key] = str(Path(value).resolve())
    return out


# -- python-can ----------------------------------------------------------------------------


def bus_label(bus_cfg: BusConfig) -> str:
    return f"{bus_cfg.interface} channel {bus_cfg.channel!r}"


def echoes_own_frames(bus_cfg: BusConfig) -> bool:
    """True when the bus delivers the node's own frames back to it."""
    return bus_cfg.interface == "udp_multicast" or bus_cfg.receive_own_messages


def open_bus(bus_cfg: BusConfig, reads: Iterable[tuple[int, bool]] | None = None) -> can.BusABC:
    """``can.Bus`` from config; any failure -> one-line :class:`BusConfigError`.

    ``reads``: the (ID, extended) frames the node reads; on ``socketcan`` with ``kernel_filters`` the
    kernel passes only those (error frames still come: python-can's error filter is separate).
    """
    from can.interfaces import VALID_INTERFACES

    iface = bus_cfg.interface
    if iface not in VALID_INTERFACES:
        raise BusConfigError(
            f"unknown CAN interface {iface!r} (python-can {can.__version__} knows: {', '.join(sorted(VALID_INTERFACES))})"
        )
    kwargs = dict(bus_cfg.options)
    if iface == "udp_multicast":
        kwargs.setdefault("fd", False)  # classic CAN, like the DBC
    if bus_cfg.receive_own_messages:
        kwargs["receive_own_messages"] = True
    if iface == "socketcan" and bus_cfg.kernel_filters and reads is not None and "can_filters" not in kwargs:
        from brdct_hil.bus.rxqueue import kernel_filters

        kwargs["can_filters"] = kernel_filters(reads)
    try:
        return make_bus(iface, bus_cfg.channel, bitrate=bus_cfg.bitrate, **kwargs)
    except Exception as exc:  # python-can drivers raise CanError, OSError, ImportError, ValueError, ...
        raise BusConfigError(f"cannot open {bus_label(bus_cfg)}: {_describe(exc)}") from None


def make_bus(interface: str, channel: str, **kwargs: Any) -> can.BusABC:
    """``can.Bus(interface=, channel=, **kwargs)``; ``udp_multicast`` is always
    :class:`~brdct_hil.bus.loopback.LoopbackMulticastBus` (loopback only, its own group only)."""
    if interface == "udp_multicast":
        from brdct_hil.bus.loopback import LoopbackMulticastBus

        return LoopbackMulticastBus(channel, **kwargs)
    return can.Bus(interface=interface, channel=channel, **kwargs)


def _describe(exc: BaseException) -> str:
    parts = []
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        text = " ".join(str(e).split())
        if isinstance(e, ModuleNotFoundError) and e.name:
            text = f"Python package {e.name!r} is not installed (pip install {e.name})"
        if text and text not in parts:
            parts.append(text)
        e = e.__cause__ or e.__context__
    return ": ".join(parts) or type(exc).__name__


class EchoFilter:
    """Tells a node's own frames (echoed back by the bus) from other nodes' frames.

    ``active`` when the bus echoes (:func:`echoes_own_frames`); then every sent frame is
    remembered until its echo arrives (bounded: the oldest are dropped after ``limit``).
    ``Message.is_rx`` is not used: python-can's socketcan reports every frame that any local
    socket sent (another process on the same vcan0, can-utils' cansend) with ``is_rx=False``
    (the kernel's MSG_DONTROUTE), so it cannot tell this node's frames from its peers'.
    """

    def __init__(self, active: bool, limit: int = 4096) -> None:
        self.active = active
        self._pending: deque[tuple[int, bool, bool, bool, bytes]] = deque(maxlen=limit)
        self.echoes = 0

    @staticmethod
    def _key(msg: can.Message) -> tuple[int, bool, bool, bool, bytes]:
        """A frame as the bus carries it: ID, ID format, remote and CAN FD flags, payload."""
        return (msg.arbitration_id, bool(msg.is_extended_id), bool(msg.is_remote_frame), bool(msg.is_fd), bytes(msg.data))

    def sent(self, msg: can.Message) -> None:
        if self.active:
            self._pending.append(self._key(msg))

    def is_echo(self, msg: can.Message) -> bool:
        if not self.active or not self._pending:
            return False
        key = self._key(msg)
        pending = self._pending
        for i in range(min(len(pending), 64)):  # echoes come back in order; look a little ahead
            if pending[i] == key:
                for _ in range(i + 1):
                    pending.popleft()
                self.echoes += 1
                return True
        return False
