"""The types every layer passes: one sensor set in, one command out, the shift phase.

The controller core returns :class:`Command` for each :class:`Measurement`; the bus edge maps
both to and from frames (:mod:`brdct_hil.bus.measure`), the safety layer checks them, the
offline loop, the soft-HIL and the log replay record them. They live here, below the control
law and the bus, so that none of those needs to import the controller to name them.

:class:`Phase` is the DBC's ``CTRL_STATUS.ShiftPhase`` value table (the codec checks that the
DBC labels are these names in lower case).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from brdct_hil.model.sensors import SensorSet

__all__ = ["Command", "Measurement", "Phase"]

#: One sensor set as decoded from the bench's frames (the record both bus sides share).
Measurement = SensorSet


class Phase(IntEnum):
    """Shift phase of the 1->2 up-shift; the values are the DBC's ``ShiftPhase`` value table."""

    FIRST_GEAR = 0  # in first gear, no shift in progress
    TORQUE_PHASE = 1
    INERTIA_PHASE = 2
    LOCKUP = 3
    SECOND_GEAR = 4
    ABORTED = 5


@dataclass(slots=True)
class Command:
    """Commands for one sample plus the controller's view (for logs and plots)."""

    t_ps_nm: float
    force1_n: float
    force2_n: float
    phase: Phase
    slip_ref_rad_s: float = float("nan")
    t_d_ref_nm: float = float("nan")
    t_v_hat_nm: float = 0.0
    d_hat_n: float = 0.0
    mu_hat: float = float("nan")
    t_c2_req_nm: float = float("nan")
    e_ps_hat_nm: float = 0.0  # the Kalman filter's PMSM-shaft torque error estimate (0 with the EH-DOB)
