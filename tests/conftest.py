"""Fixtures shared by the test modules: the configs, the codec of the shipped DBC and the
loop-shaping design (each built once per session; none of them is changed by a test)."""

import pytest

from brdct_hil.bus.codec import BusCodec
from brdct_hil.params import load_controller


@pytest.fixture(scope="session")
def ctrl_cfg():
    return load_controller()


@pytest.fixture(scope="session")
def plant_cfg():
    from sim_ecu.plant_params import load_plant

    return load_plant()


@pytest.fixture(scope="session")
def codec() -> BusCodec:
    """The codec of the DBC shipped with brdct-hil."""
    return BusCodec.default()


@pytest.fixture(scope="session")
def feedback(ctrl_cfg):  # type: ignore[no-untyped-def]
    """The Glover-McFarlane design of the default controller config (scipy: built on first use)."""
    from brdct_hil.control.design import design_feedback

    return design_feedback(ctrl_cfg)
