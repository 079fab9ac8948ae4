"""brdct-hil: CAN-bus HIL shift controller for a ball-ramp dual-clutch transmission.

Layers (dependencies point down only; ``[tool.importlinter]`` in ``pyproject.toml`` holds
them, checked by the test suite):

1. config: :mod:`brdct_hil.errors`, :mod:`brdct_hil.resources`, :mod:`brdct_hil.params`; beside them
   :mod:`brdct_hil.jit` (numba for the plain-function kernels, optional);
2. numerical core, no I/O: :mod:`brdct_hil.model` (with :mod:`brdct_hil.model.signals`, the
   ``Measurement`` / ``Command`` / ``Phase`` types every layer passes), :mod:`brdct_hil.control`
   (with the EH-DOB :mod:`brdct_hil.control.observer`); beside it, not importing it, the bus
   edge :mod:`brdct_hil.bus` (DBC codec, E2E, freshness, python-can buses);
3. :mod:`brdct_hil.safety`, :mod:`brdct_hil.nodes`;
4. the two nodes, side by side: the controller :mod:`brdct_hil.service` and the bench
   :mod:`sim_ecu` (which imports only the model, the bus edge and the config layer);
5. compositions of plant and controller: :mod:`brdct_hil.simulate`, metrics, plots, scenarios;
6. fronts (one module per subcommand): :mod:`brdct_hil.offline_cli`, :mod:`brdct_hil.run_cli`,
   :mod:`brdct_hil.dbc_cli`, :mod:`brdct_hil.config_cli`, :mod:`brdct_hil.replay`,
   :mod:`brdct_hil.campaign`, :mod:`brdct_hil.softhil`, and :mod:`brdct_hil.cli` on top.
"""

import os as _os

# One BLAS thread (unless the user set it): every matrix here is at most about 20 x 20, and
# OpenBLAS's worker threads spin after each call. Measured (benchmarks/campaign.py): the frozen
# shift, which synthesises its design every run, spent 0.81 s CPU for 0.70 s wall with the default
# threads, 0.56 s for 0.56 s with one; on a 2-core machine the spinning threads take a core from
# the second campaign worker or from a pinned 1 kHz loop. Effective when numpy is imported after
# this package (the brdct-hil commands and their worker processes).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
del _var

__version__ = "0.1.0"
