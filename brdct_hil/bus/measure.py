"""The one mapping between bus frames and the controller's ``Measurement`` / ``Command``.

The online service and the offline replay must build the controller's inputs and encode
its outputs in exactly the same way, or a replayed soft-HIL log cannot reproduce the
logged commands bit for bit. Both therefore use these functions and nothing else:

* :func:`measurement_from_frames` -- decoded SI values of the latest ``BENCH_SPEED``,
  ``BENCH_ACTUATOR``, ``BENCH_TORQUE`` (one sensor set: same E2E counter) and
  ``BENCH_STATUS`` (``Clutch1Speed``, 10 ms) -> :class:`Measurement`; with ``c2_ref`` the
  10 ms clutch-1 speed is carried forward with the 1 ms clutch-2 speed (both input shafts
  are geared to the output shaft: ``dw_c1 = (r1 rf1)/(r2 rf2) dw_c2``);
* :class:`MeasurementBuilder` -- the state that carry-forward needs (``c2_ref``: clutch-2
  speed of the first ``BENCH_SPEED`` accepted after the latest ``BENCH_STATUS``). Feed it
  every *accepted* frame in arrival order (:meth:`MeasurementBuilder.accept`), build with
  :meth:`MeasurementBuilder.measurement`;
* :func:`sensor_set_time_s` -- the controller time of sensor set ``k``: ``k * dt``
  (a product, never an accumulated sum, so both sides get the same float);
* :func:`command_signals` -- :class:`Command` + ``CtrlMode`` -> the ``CTRL_CMD`` payload
  signals for :meth:`BusCodec.encode <brdct_hil.bus.codec.BusCodec.encode>`.

``k`` is the lockstep cycle index: 0 for the first sensor set of the run, +1 per set
(the 4-bit counter unwrapped: ``Counter == k mod 16``).
"""

from __future__ import annotations

from collections.abc import Mapping

from brdct_hil.bus.contract import SENSOR_SET, CtrlMode
from brdct_hil.model.signals import Command, Measurement
from brdct_hil.params import ControllerConfig

__all__ = [
    "COMMAND_FRAME",
    "COMMAND_SIGNALS",
    "MEASUREMENT_FRAMES",
    "STATUS_FRAME",
    "SUPERVISOR_FRAME",
    "MeasurementBuilder",
    "command_signals",
    "measurement_from_frames",
    "sensor_set_time_s",
]

#: Frames one Measurement is built from: the sensor set plus the 10 ms status frame.
STATUS_FRAME = "BENCH_STATUS"
MEASUREMENT_FRAMES: tuple[str, ...] = (*SENSOR_SET, STATUS_FRAME)
COMMAND_FRAME = "CTRL_CMD"
SUPERVISOR_FRAME = "SUPERVISOR_REQ"

#: Measurement field <- (frame, signal).
_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("w_ps_rad_s", "BENCH_SPEED", "PsSpeed"),
    ("w_c1_rad_s", "BENCH_STATUS", "Clutch1Speed"),
    ("w_c2_rad_s", "BENCH_SPEED", "Clutch2Speed"),
    ("w_v_rad_s", "BENCH_SPEED", "WheelSpeed"),
    ("theta1_rad", "BENCH_ACTUATOR", "Act1Angle"),
    ("force1_n", "BENCH_ACTUATOR", "Act1Force"),
    ("theta2_rad", "BENCH_ACTUATOR", "Act2Angle"),
    ("force2_n", "BENCH_ACTUATOR", "Act2Force"),
    ("t_ps_nm", "BENCH_TORQUE", "PsTorque"),
    ("t_d_nm", "BENCH_TORQUE", "DriveTorque"),
)

#: CTRL_CMD signal <- Command attribute (CtrlMode comes from the caller).
COMMAND_SIGNALS: Mapping[str, str] = {
    "PmsmTorqueCmd": "t_ps_nm",
    "Act1ForceCmd": "force1_n",
    "Act2ForceCmd": "force2_n",
}


def measurement_from_frames(
    values_by_frame: Mapping[str, Mapping[str, float]],
    t_s: float,
    *,
    c2_ref: float | None = None,
    c1_per_c2: float = 0.0,
) -> Measurement:
    """The controller's :class:`Measurement` from decoded frame values (SI, as the codec returns them).

    ``values_by_frame`` maps frame name -> {signal: value} and must hold every frame of
    :data:`MEASUREMENT_FRAMES`; extra frames and signals are ignored. Values are used as
    they are (no filtering, no clipping). A missing frame or signal raises ``KeyError``
    naming it.

    ``c2_ref`` (clutch-2 speed when the latest ``BENCH_STATUS`` came, see
    :class:`MeasurementBuilder`) carries the 10 ms clutch-1 speed forward:
    ``w_c1 = Clutch1Speed + c1_per_c2 * (Clutch2Speed - c2_ref)``; None: ``w_c1 = Clutch1Speed``.
    """
    out: dict[str, float] = {}
    for fld, frame, signal in _FIELDS:
        try:
            values = values_by_frame[frame]
        except KeyError:
            raise KeyError(f"measurement_from_frames: no values of frame {frame}") from None
        try:
            out[fld] = values[signal]
        except KeyError:
            raise KeyError(f"measurement_from_frames: frame {frame} lacks signal {signal}") from None
    if c2_ref is not None:
        out["w_c1_rad_s"] += c1_per_c2 * (out["w_c2_rad_s"] - c2_ref)
    return Measurement(t_s=t_s, **out)


class MeasurementBuilder:
    """Measurement construction with the clutch-1 carry-forward state (service and replay).

    ``c1_per_c2`` is ``(r1 rf1) / (r2 rf2)`` (:meth:`from_config`). Call :meth:`accept` for
    every frame the receiver accepted, in arrival order, before building the measurement
    of a set that frame completed.
    """

    __slots__ = ("c1_per_c2", "c2_ref")

    def __init__(self, c1_per_c2: float) -> None:
        self.c1_per_c2 = c1_per_c2
        self.c2_ref: float | None = None

    @classmethod
    def from_config(cls, cfg: ControllerConfig) -> MeasurementBuilder:
        return cls(cfg.powertrain.ratio1 / cfg.powertrain.ratio2)

    def accept(self, name: str, values: Mapping[str, float]) -> None:
        if name == STATUS_FRAME:
            self.c2_ref = None  # paired with the next BENCH_SPEED (the bench sends status first)
        elif name == "BENCH_SPEED" and self.c2_ref is None:
            self.c2_ref = values["Clutch2Speed"]

    def measurement(self, values_by_frame: Mapping[str, Mapping[str, float]], t_s: float) -> Measurement:
        return measurement_from_frames(values_by_frame, t_s, c2_ref=self.c2_ref, c1_per_c2=self.c1_per_c2)


def sensor_set_time_s(k: int, sample_time_s: float) -> float:
    """Controller time of sensor set ``k`` (lockstep cycle index): ``k * sample_time_s``."""
    return k * sample_time_s


def command_signals(cmd: Command, mode: CtrlMode | int) -> dict[str, float]:
    """``CTRL_CMD`` payload signals for ``cmd`` sent in controller mode ``mode``.

    The values are the command as the controller returned it; the codec quantises
    (round to the DBC resolution) and range-checks when encoding.
    """
    out: dict[str, float] = {sig: getattr(cmd, attr) for sig, attr in COMMAND_SIGNALS.items()}
    out["CtrlMode"] = int(mode)
    return out
