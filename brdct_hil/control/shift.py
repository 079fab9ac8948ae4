"""Shift phase machine of the 1->2 power-on up-shift (paper Sec. II-A and V).

``FIRST_GEAR -> TORQUE_PHASE -> INERTIA_PHASE -> LOCKUP -> SECOND_GEAR``; ``ABORTED`` is the
safe-state exit. Pure logic: times and speeds come in, the phase goes out.
"""

from __future__ import annotations

from brdct_hil.model.signals import Phase
from brdct_hil.params import ShiftParams

__all__ = ["RPM", "Phase", "ShiftSequencer"]

RPM = 2.0 * 3.141592653589793 / 60.0  # rad/s per rpm


class ShiftSequencer:
    """Decides the phase; records when each phase started."""

    def __init__(self, p: ShiftParams) -> None:
        self.p = p
        self.phase = Phase.FIRST_GEAR
        self.requested = False
        self.phase_start_s: dict[Phase, float] = {}

    def request(self) -> None:
        """A shift request (supervisor frame or offline scenario)."""
        if self.phase == Phase.FIRST_GEAR:
            self.requested = True

    def abort(self, t_s: float) -> None:
        self._enter(Phase.ABORTED, t_s)

    def _enter(self, phase: Phase, t_s: float) -> None:
        self.phase = phase
        self.phase_start_s[phase] = t_s

    @property
    def completed(self) -> bool:
        """The shift reached second gear (an abort after it is the end of the run, not a failed shift)."""
        return Phase.SECOND_GEAR in self.phase_start_s

    def elapsed(self, t_s: float) -> float:
        """Time since the current phase began [s]."""
        return t_s - self.phase_start_s.get(self.phase, t_s)

    def advance(self, t_s: float, clutch1_speed_rad_s: float, slip_rad_s: float) -> Phase:
        """One sample of the transition logic; returns the (possibly new) phase."""
        p, ph = self.p, self.phase
        if ph == Phase.FIRST_GEAR:
            self.phase_start_s.setdefault(Phase.FIRST_GEAR, t_s)
            if self.requested and clutch1_speed_rad_s >= p.trigger_clutch1_rpm * RPM:
                self._enter(Phase.TORQUE_PHASE, t_s)
        elif ph == Phase.TORQUE_PHASE:
            if self.elapsed(t_s) >= p.tp_duration_s - 1e-9:
                self._enter(Phase.INERTIA_PHASE, t_s)
        elif ph == Phase.INERTIA_PHASE:
            tau = self.elapsed(t_s)
            if (tau >= p.ip_duration_s - 1e-9 and abs(slip_rad_s) < p.lockup_slip_rad_s) or (
                tau >= p.ip_duration_s + p.lockup_timeout_s
            ):
                self._enter(Phase.LOCKUP, t_s)
        elif ph == Phase.LOCKUP:
            if self.elapsed(t_s) >= p.lockup_ramp_s - 1e-9:
                self._enter(Phase.SECOND_GEAR, t_s)
        return self.phase
