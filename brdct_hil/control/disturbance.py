"""What the controller needs of a disturbance estimator for ``D = [T_v, d]`` (one interface).

Two estimators implement it: the EH-DOB of eq. 48-55 as the paper writes it
(:class:`brdct_hil.control.observer.EHDOB`) and the Kalman filter with disturbance states
(:class:`brdct_hil.control.estimator.DisturbanceKalman`). :class:`ShiftController
<brdct_hil.control.controller.ShiftController>` drives either through this interface only:

* :meth:`reset` once with the first measurement ``x`` (eq. 17a, the Kalman filter with the
  wheel speed appended), then every sample :meth:`update` with the new measurement and
  :meth:`set_inputs` with the inputs acting until the next one (zero-order hold);
* :meth:`hold` while no model fits the clutches (e.g. clutch 1 breaking away), :meth:`coast`
  while held, and :meth:`reset_channel` when a disturbance becomes observable again;
* :attr:`d_hat` ``[T_v_hat N m, d_hat N]``, :attr:`started`, :attr:`held`, :attr:`mode`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence


class DisturbanceEstimator(ABC):
    """Base of the estimators of ``D = [T_v, d]``: the state flags every one keeps, the methods it must have."""

    _started: bool = False
    _held: bool = False
    _mode: int = 0
    d_hat: list[float]

    @property
    def started(self) -> bool:
        """:meth:`reset` has run (a previous measurement exists)."""
        return self._started

    @property
    def held(self) -> bool:
        """``D_hat`` frozen by :meth:`hold` until the next :meth:`update`."""
        return self._held

    @property
    def mode(self) -> int:
        """The clutch model of the last sample (0: eq. 16, clutch 1 open; 1: clutch 1 locked)."""
        return self._mode

    @property
    def e_ps_hat(self) -> float:
        """A torque error on the PMSM shaft [N m] where the estimator has one (the Kalman filter's
        ``e_ps``); 0 otherwise (the EH-DOB estimates ``D = [T_v, d]`` only)."""
        return 0.0

    @property
    def estimates_ps_error(self) -> bool:
        """Whether :attr:`e_ps_hat` is an estimate (else it stays 0 and the law has nothing to compensate)."""
        return False

    @property
    def first_gear_mode(self) -> int:
        """The clutch model used in first gear (clutch 1 locked, clutch 2 open): the locked model, 1."""
        return 1

    @abstractmethod
    def reset(self, x: Sequence[float], f1: float, estimate: Sequence[float] = (0.0, 0.0), mode: int = 0) -> None:
        """Start at the measurement ``x`` with ``D_hat = estimate``."""

    @abstractmethod
    def reset_channel(self, channel: int, estimate: float = 0.0) -> None:
        """Restart one disturbance (``0``: T_v, ``1``: d) at ``estimate``."""

    @abstractmethod
    def hold(self, rollback_samples: int = 0) -> None:
        """Freeze ``D_hat``; optionally restore the estimate of ``rollback_samples`` ago."""

    @abstractmethod
    def coast(self, x: Sequence[float]) -> None:
        """While held: carry what the estimator can carry without a fitting clutch model."""

    @abstractmethod
    def set_inputs(self, t_ps_nm: float, t_c2_model_nm: float, t_c1_nm: float) -> None:
        """The inputs acting over the coming sample (zero-order hold)."""

    @abstractmethod
    def update(self, x: Sequence[float], f1: float, mode: int = 0) -> tuple[float, float]:
        """Advance one sample to the measurement ``x``; returns ``(T_v_hat, d_hat)``."""
