"""Fixtures shared by the test modules: the configs, the codec of the shipped DBC and the
loop-shaping design (each built once per session; none of them is changed by a test), and the
node config of a two-process pair on a loopback multicast group of its own."""

import random
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from brdct_hil.bus.codec import BusCodec
from brdct_hil.bus.interfaces import load_node_config, node_config_to_mapping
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


@pytest.fixture(scope="session")
def udp_pair_config():  # type: ignore[no-untyped-def]
    """Factory ``make(path, duration_s, mode=None) -> (node, path)``: the default node config on a
    loopback multicast group and port drawn for the call (concurrent runs never hear each other),
    the bench running ``duration_s``, in timing ``mode`` (default: the config's), written to the
    YAML file ``path`` for ``brdct-hil sim-ecu`` and ``brdct-hil run``."""
    rnd = random.SystemRandom()

    def make(path: Path, duration_s: float, mode: str | None = None):  # type: ignore[no-untyped-def]
        node = load_node_config()
        group = f"239.255.{rnd.randrange(1, 255)}.{rnd.randrange(1, 255)}"
        node = replace(node, bus=replace(node.bus, interface="udp_multicast", channel=group, options={"port": rnd.randrange(20000, 60000)}),
                       ecu=replace(node.ecu, duration_s=duration_s))
        if mode is not None:
            node = replace(node, timing=replace(node.timing, mode=mode))
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(yaml.safe_dump(node_config_to_mapping(node), sort_keys=False), encoding="utf-8")
        return node, path

    return make
