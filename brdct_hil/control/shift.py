"""Shift phase machine of the 1->2 power-on up-shift (paper Sec. II-A and V).

``FIRST_GEAR -> TORQUE_PHASE -> INERTIA_PHASE -> LOCKUP -> SECOND_GEAR``; ``ABORTED`` is the
safe-state exit. Pure logic: times and speeds come in, the phase goes out. The transitions are
:func:`brdct_hil.control.core_kernel.seq_advance` (the controller's compiled sample runs the same
function); :class:`ShiftSequencer` is their object form over the controller's state, or over
its own.
"""

from __future__ import annotations

import math
from typing import Any

from brdct_hil.control import core_kernel as core
from brdct_hil.model.signals import Phase
from brdct_hil.params import ShiftParams

__all__ = ["RPM", "Phase", "ShiftSequencer", "shift_constants"]

RPM = core.RPM  # rad/s per rpm
_PHASES = tuple(Phase)


def shift_constants(p: ShiftParams, c: Any) -> None:
    """Write the shift parameters into the core's constants ``c`` (:mod:`~brdct_hil.control.core_kernel`)."""
    c[core.SH_TPS], c[core.SH_CLAMP], c[core.SH_OPEN] = p.t_ps_nm, p.clamp_force_n, p.open_force_n
    c[core.SH_TRIGGER_RPM], c[core.SH_TP_DUR], c[core.SH_IP_DUR] = p.trigger_clutch1_rpm, p.tp_duration_s, p.ip_duration_s
    c[core.SH_MARGIN], c[core.SH_LOCK_SLIP], c[core.SH_LOCK_RAMP] = p.tp_capacity_margin, p.lockup_slip_rad_s, p.lockup_ramp_s
    c[core.SH_LOCK_TIMEOUT], c[core.SH_TP_FCOMP] = p.lockup_timeout_s, 1.0 if p.tp_force_compensation else 0.0
    c[core.SH_IP_RAMP] = p.ip_compensation_ramp_s


class ShiftSequencer:
    """Decides the phase; records when each phase started.

    ``state``/``consts``: the controller's flat state and constants (it shares them); by default
    a state and constants of its own.
    """

    def __init__(self, p: ShiftParams, state: Any = None, consts: Any = None) -> None:
        self.p = p
        if state is None:
            consts = [0.0] * core.P_HEAD
            shift_constants(p, consts)
            state = [0.0] * core.H_WPS  # the scalars and the slip ring (empty: core.locked_early never fires)
            core.reset_state(state, consts)
        self._s, self._c = state, consts

    @property
    def phase(self) -> Phase:
        return _PHASES[int(self._s[core.PHASE])]

    @property
    def requested(self) -> bool:
        return bool(self._s[core.REQUESTED] != 0.0)

    @property
    def phase_start_s(self) -> dict[Phase, float]:
        """Start time of every phase entered so far."""
        starts = (float(self._s[core.ST0 + i]) for i in range(len(_PHASES)))
        return {ph: t for ph, t in zip(_PHASES, starts) if not math.isnan(t)}

    def request(self) -> None:
        """A shift request (supervisor frame or offline scenario)."""
        if self.phase == Phase.FIRST_GEAR:
            self._s[core.REQUESTED] = 1.0

    def abort(self, t_s: float) -> None:
        core.enter_phase(self._s, float(Phase.ABORTED), t_s)

    @property
    def completed(self) -> bool:
        """The shift reached second gear (an abort after it is the end of the run, not a failed shift)."""
        return not math.isnan(self._s[core.ST0 + Phase.SECOND_GEAR])

    def elapsed(self, t_s: float) -> float:
        """Time since the current phase began [s]."""
        return float(core.elapsed(self._s, t_s))

    def advance(self, t_s: float, clutch1_speed_rad_s: float, slip_rad_s: float) -> Phase:
        """One sample of the transition logic; returns the (possibly new) phase."""
        return _PHASES[int(core.seq_advance(self._s, self._c, t_s, clutch1_speed_rad_s, slip_rad_s))]
