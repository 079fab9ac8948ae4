"""Safety parameters: typed, validated, loaded whole from ``config/safety.yaml``.

The dataclasses use the project's :func:`brdct_hil.params.load_yaml` machinery (``spec()``
range rules, unknown/missing key detection, one :class:`~brdct_hil.errors.ConfigError`
listing every problem, nothing half-applied). :func:`check_against_codec` adds the rules
that need the DBC (frame and signal names exist, command limits fit the DBC ranges); it
names the file and the dotted key too.

Units are in the field names (``_s``, ``_n``, ``_nm``, ``_rad_s``, ``_per_s``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from brdct_hil.errors import ConfigError, shown
from brdct_hil.params import CONFIG_DIR, from_mapping, join_errors, read_yaml, spec

if TYPE_CHECKING:
    from brdct_hil.bus.codec import BusCodec

__all__ = [
    "COMMAND_REFERENCES",
    "NODE_RX_KEYS",
    "BusErrorParams",
    "PlausibilityParams",
    "RxCheckParams",
    "SafeStateParams",
    "SafetyParams",
    "StuckParams",
    "StuckSignalParams",
    "TieUpParams",
    "TxGateParams",
    "check_against_codec",
    "load_safety",
    "split_signal_key",
]

#: Excitation references of the stuck-at check that are commands, not measurements.
COMMAND_REFERENCES = ("Act1ForceCmd", "Act2ForceCmd")


def split_signal_key(key: str) -> tuple[str, str] | None:
    """``"FRAME.Signal"`` -> ``("FRAME", "Signal")``; None when the key has another shape."""
    frame, dot, signal = key.partition(".")
    if not dot or not frame or not signal or "." in signal:
        return None
    return frame, signal


@dataclass(frozen=True)
class RxCheckParams:
    """Hold-last-value, supervisor and unknown-ID rules of the receive stage.

    E2E and freshness (``timeout_factor``, ``max_delta_counter``, ``bad_counter_limit``) are the
    node config's ``rx`` section (:class:`~brdct_hil.bus.interfaces.RxOptions`): both nodes judge
    their inputs with them, and each threshold has one home (:data:`NODE_RX_KEYS`).
    """

    hold_max_cycles: int = spec("nonneg", within=(0, 100), why="hold-last-value only for a bounded number of cycles: at most 0.1 s at 1 ms")  # controller cycles a message may be held (last usable values) before a fault
    supervisor_required: bool = spec()  # SUPERVISOR_REQ must stay fresh while armed (the stop button must reach us)
    unknown_id_limit: float = spec("positive", within=(1.0, 1e4), why="a level above 10^4 frames never trips on a babbling node within a shift")  # leaky level of unknown-ID frames that is a fault (foreign/babbling node)
    unknown_id_leak_per_s: float = spec("nonneg", within=(0.0, 1e4), why="beyond the frame rate of a 1 Mbit/s bus (about 7400/s) the level could never rise")  # the unknown-ID level leaks this much per second


#: ``rx`` keys whose home is the node config (``config/softhil.yaml`` ``rx:``), not the safety file.
NODE_RX_KEYS = ("timeout_factor", "max_delta_counter", "bad_counter_limit")


@dataclass(frozen=True)
class PlausibilityParams:
    """Physical plausibility of the sensor values (speeds vs. gear ratios, ranges)."""

    lock_detect_rad_s: float = spec("positive", within=(0.0, 10.0), why="a locked clutch slips < 0.1 rad/s; 10 rad/s is a slipping clutch")  # |w_ps - w_ck| below this: clutch k counts as locked
    expect_locked_slip_rad_s: float = spec("positive", within=(0.0, 10.0), why="a closed clutch slips < 0.1 rad/s; 10 rad/s is a slipping clutch")  # a clutch the phase says is closed may slip at most this
    expect_locked_after_s: float = spec("nonneg", within=(0.0, 10.0), why="a clutch closes well within a second")  # ... checked from this long after arming / entering the phase
    ratio_tol_rad_s: float = spec("positive", within=(0.0, 50.0), why="a tolerance above 50 rad/s accepts any speed pair")  # |w_c1 - r1 rf1 w_c2 / (r2 rf2)| <= tol + rel |w_c1| with a clutch locked
    ratio_tol_rel: float = spec("unit")
    wheel_tol_rad_s: float = spec("positive", within=(0.0, 50.0), why="a tolerance above 50 rad/s accepts any speed pair")  # |w_c2 / (r2 rf2) - w_v|: drive-shaft twist rate bound
    speed_skew_max_s: float = spec("positive", within=(0.0, 1.0), why="BENCH_STATUS comes every 10 ms; above 1 s unrelated samples are compared")  # BENCH_SPEED may be this much older than BENCH_STATUS for the cross check
    set_skew_max_frames: int = spec("nonneg", within=(0, 15), why="the 4-bit counter cannot tell a larger drift")  # sensor-set counters may drift this far from their first alignment
    ranges: dict[str, list[float]] = spec()  # "FRAME.Signal": [min, max] physical range (inside the DBC range)
    gradients: dict[str, float] = spec()  # "FRAME.Signal": largest change between consecutive frames
    ratio_confirm_checks: int = spec("positive", default=2, within=(1, 10), why="one BENCH_STATUS every 10 ms: 10 checks is 0.1 s to detect a broken shaft")  # implausible speeds-vs-ratios checks among the last ratio_confirm_window before that is a PLAUSIBILITY verdict
    ratio_confirm_window: int = spec("positive", default=4, within=(1, 20), why="one BENCH_STATUS every 10 ms: a window of 20 checks spans 0.2 s")  # the BENCH_STATUS checks ratio_confirm_checks counts over
    ratio_longterm_checks: int = spec("positive", default=5, within=(1, 1000), why="a count within the long window")  # implausible (or unchecked) checks among the last ratio_longterm_window: a verdict too (a sensor wrong at every 4th check never fills the short window)
    ratio_longterm_window: int = spec("positive", default=50, within=(1, 1000), why="one BENCH_STATUS every 10 ms: 1000 checks span 10 s")  # the BENCH_STATUS checks ratio_longterm_checks counts over

    def check(self) -> list[tuple[str, str]]:
        errors = []
        if self.ratio_confirm_checks > self.ratio_confirm_window:
            errors.append(("ratio_confirm_checks", f"must be <= ratio_confirm_window ({self.ratio_confirm_window}), got {self.ratio_confirm_checks}"))
        if self.ratio_longterm_checks > self.ratio_longterm_window:
            errors.append(("ratio_longterm_checks", f"must be <= ratio_longterm_window ({self.ratio_longterm_window}), got {self.ratio_longterm_checks}"))
        for key, rng in self.ranges.items():
            if split_signal_key(key) is None:
                errors.append((f"ranges.{key}", "key must be FRAME.Signal"))
            elif len(rng) != 2 or not rng[0] < rng[1]:
                errors.append((f"ranges.{key}", f"needs [min, max] with min < max, got {shown(rng)}"))
        for key, step in self.gradients.items():
            if split_signal_key(key) is None:
                errors.append((f"gradients.{key}", "key must be FRAME.Signal"))
            elif not step > 0.0:
                errors.append((f"gradients.{key}", f"must be > 0, got {shown(step)}"))
        return errors


@dataclass(frozen=True)
class StuckSignalParams:
    """Stuck-at rule of one signal: bit-identical for ``frames`` accepted frames while its counter moves.

    ``excite``: when set, the freeze only counts while this reference moved by at least
    ``min_change`` over the frozen run (a commanded force ``Act1ForceCmd``/``Act2ForceCmd``, or a
    measured ``FRAME.Signal``) -- for sensors whose noise is below one DBC step, which legitimately
    repeat while the true value is constant. Values ``<= exempt_below`` or ``>= exempt_above`` are
    end-stop / saturation readings that may repeat forever (retracted ramp, ramp end stop, a speed
    of exactly 0 clipped at the DBC minimum). Values with ``|value| < exempt_within`` are exempt too:
    a shaft near standstill, whose encoder's speed estimate moves by less than one DBC step between
    its few edges, legitimately reads a constant for ``frames`` cycles.
    """

    frames: int = spec("positive", within=(2, 100000), why="stuck after 2..10^5 frames (100 s at 1 ms)")
    excite: str = spec()
    min_change: float = spec("nonneg")
    exempt_below: float = spec()
    exempt_above: float = spec()
    exempt_within: float = spec("nonneg", default=0.0, within=(0.0, 1e3), why="a standstill band, not a range")

    def check(self) -> list[tuple[str, str]]:
        errors = []
        if self.exempt_below >= self.exempt_above:
            errors.append(("exempt_below", "must be below exempt_above"))
        if self.excite and self.excite not in COMMAND_REFERENCES and split_signal_key(self.excite) is None:
            errors.append(("excite", f"must be empty, {' or '.join(COMMAND_REFERENCES)}, or FRAME.Signal"))
        return errors


@dataclass(frozen=True)
class StuckParams:
    enabled: bool = spec()
    signals: dict[str, StuckSignalParams] = spec()  # "FRAME.Signal" -> rule

    def check(self) -> list[tuple[str, str]]:
        return [(f"signals.{k}", "key must be FRAME.Signal") for k in self.signals if split_signal_key(k) is None]


@dataclass(frozen=True)
class TieUpParams:
    """Tie-up guard: torque capacities estimated from the commanded forces (ball-ramp eq. 7/13/15)."""

    mu: float = spec("positive", within=(0.01, 1.0), why="a clutch friction coefficient")  # friction coefficient of the capacity estimate
    single_capacity_nm: float = spec("nonneg", within=(0.0, 1000.0), why="a clutch torque capacity")  # outside the torque phase the weaker clutch may hold at most this
    tp_gain: float = spec("positive", within=(0.0, 10.0), why="a multiple of the source torque")  # torque phase: cap1 + cap2 <= tp_gain |T_ps| + tp_margin_nm
    tp_margin_nm: float = spec("nonneg", within=(0.0, 1000.0), why="a clutch torque")


@dataclass(frozen=True)
class TxGateParams:
    """What the controller may send: IDs, absolute limits, rate limits, tie-up."""

    allowed_frames: list[str] = spec()
    t_ps_min_nm: float = spec()
    t_ps_max_nm: float = spec()
    force_min_n: float = spec()
    force_max_n: float = spec()
    t_ps_rate_nm_s: float = spec("positive", within=(0.0, 6e5), why="the DBC span of PmsmTorqueCmd (600 N m) per 1 ms cycle: beyond it no limit at all")  # per cycle: t_ps_rate_nm_s * sample_time_s
    force_rate_n_s: float = spec("positive", within=(0.0, 4e6), why="the DBC span of the force commands (4000 N) per 1 ms cycle: beyond it no limit at all")
    rate_max_gap_cycles: int = spec("positive", within=(1, 100), why="a late cycle moves a bounded number of steps")  # a late cycle may move at most this many cycle steps
    tie_up: TieUpParams = spec()

    def check(self) -> list[tuple[str, str]]:
        errors = []
        if not self.t_ps_min_nm <= 0.0 <= self.t_ps_max_nm or self.t_ps_min_nm >= self.t_ps_max_nm:
            errors.append(("t_ps_min_nm", "needs t_ps_min_nm <= 0 <= t_ps_max_nm and min < max"))
        if self.force_min_n >= self.force_max_n:
            errors.append(("force_min_n", "must be below force_max_n"))
        if not self.allowed_frames:
            errors.append(("allowed_frames", "must name at least one frame"))
        return errors


@dataclass(frozen=True)
class SafeStateParams:
    """The safe state and the arming rules of the fault state machine."""

    safe_force_n: float = spec()  # actuator force of the safe state (open clutch)
    torque_ramp_nm_s: float = spec("positive", within=(300.0, 6e5), why="the safe state takes the PMSM from its DBC limit 300 N m to zero within 1 s")  # PMSM torque to zero first, at this rate
    force_ramp_n_s: float = spec("positive", within=(3000.0, 4e6), why="the safe state takes an actuator across its DBC span within about 1 s")  # then both actuators to safe_force_n at this rate
    arm_fresh_s: float = spec("nonneg", within=(0.0, 60.0), why="fresh inputs for up to a minute")  # initial arm: run requested and inputs fresh+plausible this long
    rearm_fresh_s: float = spec("nonneg", within=(0.0, 60.0), why="fresh inputs for up to a minute")  # reset accepted only after inputs fresh+plausible this long


@dataclass(frozen=True)
class BusErrorParams:
    """SocketCAN error frames and send failures."""

    send_retries: int = spec("nonneg", within=(0, 100), why="immediate retries within one cycle")  # immediate retries of a transient send failure (ENOBUFS, buffer full)
    send_fail_limit: int = spec("positive", within=(1, 1000), why="failed sends before a comms fault: at most 1 s at 1 ms")  # this many consecutive failed sends: comms fault (BUS_ERROR)
    error_frame_limit: float = spec("positive", within=(1.0, 1e4), why="a level above 10^4 error frames never trips within a shift")  # leaky level of error frames that is a fault (BUS_ERROR)
    error_frame_leak_per_s: float = spec("nonneg", within=(0.0, 1e4), why="beyond the frame rate of the bus the level could never rise")
    fault_on_error_passive: bool = spec()  # error-passive (TX or RX) is a fault, not only a warning


@dataclass(frozen=True)
class SafetyParams:
    rx: RxCheckParams = spec()
    plausibility: PlausibilityParams = spec()
    stuck: StuckParams = spec()
    tx: TxGateParams = spec()
    safe_state: SafeStateParams = spec()
    bus: BusErrorParams = spec()

    def check(self) -> list[tuple[str, str]]:
        errors = []
        tx, ss = self.tx, self.safe_state
        if not tx.force_min_n <= ss.safe_force_n <= tx.force_max_n:
            errors.append(("safe_state.safe_force_n", "must lie within tx.force_min_n..tx.force_max_n"))
        if ss.torque_ramp_nm_s > tx.t_ps_rate_nm_s:
            errors.append(("safe_state.torque_ramp_nm_s", "must not exceed tx.t_ps_rate_nm_s (the gate would clamp the ramp)"))
        if ss.force_ramp_n_s > tx.force_rate_n_s:
            errors.append(("safe_state.force_ramp_n_s", "must not exceed tx.force_rate_n_s (the gate would clamp the ramp)"))
        return errors


def load_safety(path: str | Path | None = None, codec: BusCodec | None = None) -> SafetyParams:
    """Safety parameters (default ``config/safety.yaml``); with ``codec`` also the DBC rules."""
    source = Path(path) if path is not None else CONFIG_DIR / "safety.yaml"
    data = read_yaml(source)
    rx = data.get("rx") if isinstance(data, Mapping) else None
    moved = [k for k in NODE_RX_KEYS if isinstance(rx, Mapping) and k in rx]
    if moved:
        raise ConfigError(f"{source}: " + join_errors([
            f"rx.{k}: set in the node config's rx section (E2E and freshness of both nodes), not in the safety file"
            for k in moved]))
    params = from_mapping(SafetyParams, data, str(source))
    if codec is not None:
        check_against_codec(params, codec, source)
    return params


def check_against_codec(params: SafetyParams, codec: BusCodec, source: str | Path = "safety config") -> None:
    """Raise one ConfigError (naming ``source`` and every bad key) when ``params`` do not fit the DBC."""
    errors: list[str] = []
    names = set(codec.names)

    def signal_ok(where: str, key: str) -> tuple[str, str] | None:
        parts = split_signal_key(key)
        if parts is None or parts[0] not in names:
            errors.append(f"{where}: no frame {key.partition('.')[0]!r} in {codec.path}")
            return None
        if parts[1] not in codec.signal_names(parts[0]):
            errors.append(f"{where}: frame {parts[0]} has no signal {parts[1]!r}")
            return None
        return parts

    for key, (lo, hi) in ((k, v) for k, v in params.plausibility.ranges.items() if len(v) == 2):
        parts = signal_ok(f"plausibility.ranges.{key}", key)
        if parts is not None:
            dlo, dhi = codec.signal_range(*parts)
            if lo < dlo or hi > dhi:
                errors.append(f"plausibility.ranges.{key}: [{lo:g}, {hi:g}] exceeds the DBC range [{dlo:g}, {dhi:g}]")
    for key in params.plausibility.gradients:
        signal_ok(f"plausibility.gradients.{key}", key)
    for key, rule in params.stuck.signals.items():
        signal_ok(f"stuck.signals.{key}", key)
        if rule.excite and rule.excite not in COMMAND_REFERENCES:
            signal_ok(f"stuck.signals.{key}.excite", rule.excite)
    for i, frame in enumerate(params.tx.allowed_frames):
        if frame not in names:
            errors.append(f"tx.allowed_frames[{i}]: no frame {frame!r} in {codec.path}")
    if "CTRL_CMD" in names:
        tx = params.tx
        for key, signal, value in (
            ("tx.t_ps_min_nm", "PmsmTorqueCmd", tx.t_ps_min_nm), ("tx.t_ps_max_nm", "PmsmTorqueCmd", tx.t_ps_max_nm),
            ("tx.force_min_n", "Act1ForceCmd", tx.force_min_n), ("tx.force_max_n", "Act1ForceCmd", tx.force_max_n),
            ("tx.force_min_n", "Act2ForceCmd", tx.force_min_n), ("tx.force_max_n", "Act2ForceCmd", tx.force_max_n),
        ):  # fmt: skip
            lo, hi = codec.signal_range("CTRL_CMD", signal)
            if not lo <= value <= hi:
                errors.append(f"{key}: {value:g} outside the DBC range [{lo:g}, {hi:g}] of CTRL_CMD.{signal}")
    if errors:
        unique = list(dict.fromkeys(errors))
        raise ConfigError(f"{source}: " + join_errors(unique))
