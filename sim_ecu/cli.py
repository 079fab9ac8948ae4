"""Front: ``brdct-hil sim-ecu --config FILE`` (the virtual bench ECU as its own process)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from brdct_hil.bus.interfaces import load_node_config, open_bus
from brdct_hil.bus.timing import StopFlag, exit_status, stop_on_signals
from brdct_hil.outdir import out_dir_arg, prepare_out_dir
from brdct_hil.nodes.realtime import apply_realtime


def run_ecu(config: str | Path | None, out: str | Path | None, *, json_result: str | Path | None = None,
            inject: list[str] | None = None) -> int:
    from brdct_hil.bus.codec import BusCodec, default_dbc_path
    from sim_ecu.ecu import BenchEcu
    from sim_ecu.inject import Injector

    node = load_node_config(config)
    out_dir = prepare_out_dir(out, "--out") if out is not None else prepare_out_dir(node.out_dir, f"{config}: out_dir")
    codec = BusCodec(node.dbc or default_dbc_path())
    faults = Injector(inject, codec) if inject else None  # a bad SPEC: one line, before the bus opens
    stop = StopFlag()
    with stop_on_signals(stop, until_exit=True):  # a second signal only repeats the stop, until the process exits
        setup = BenchEcu.setup(node, codec=codec, injector=faults)  # configs checked, plant compiled before the bus opens
        if faults is not None:  # a spec this run cannot act on: one line, before the bus opens
            faults.check_run(node.ecu.duration_s if node.ecu.duration_s is not None else setup.plant_cfg.duration_s,
                             node.ecu.supervisor)
        with apply_realtime(node.realtime, timing_mode=node.timing.mode) as rt:  # not permitted: one line (exit 2 when required), before any frame
            bus = open_bus(node.bus, setup.reads())
            try:
                with BenchEcu(node, bus, out_dir, stop=stop, setup=setup, rt=rt) as ecu:
                    ecu.run()
            finally:
                bus.shutdown()
        res = ecu.result()
        if json_result is not None:
            Path(json_result).write_text(json.dumps(dataclasses.asdict(res), indent=2) + "\n", encoding="utf-8")
        safe = f", safe state: {res.safe_reason}" if res.safe_reason else ""
        print(f"brdct-hil sim-ecu: {res.end_reason}; {res.cycles} cycles, bench {res.state}{safe}, "
              f"frames rx {res.frames_rx} tx {res.frames_tx}")
        print(f"wrote {out_dir / 'ecu_truth.csv'}, {out_dir / 'ecu_rx_stats.json'}")
        return exit_status("sim-ecu", stop, res.failure)


def _cmd(args: argparse.Namespace) -> int:
    from sim_ecu.inject import load_specs

    inject = [s.text for path in args.inject_file for s in load_specs(path)] + list(args.inject)
    return run_ecu(args.config, args.out, json_result=args.json_result, inject=inject)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "sim-ecu",
        help="the virtual bench ECU on a CAN bus (plant truth, sensor frames, heartbeat watch)",
        description="Integrate the BR-DCT plant truth, publish the bench's sensor frames (DBC quantisation + noise), "
        "apply CTRL_CMD (zero-order hold), watch the controller heartbeat; optionally play the test supervisor.",
    )
    p.add_argument("--config", type=Path, required=True, metavar="FILE", help="node config, e.g. config/softhil.yaml")
    p.add_argument("--out", type=out_dir_arg, default=None, metavar="DIR", help="output folder (default: out_dir of the config)")
    p.add_argument("--json-result", type=Path, default=None, metavar="FILE", help=argparse.SUPPRESS)
    p.add_argument("--inject", action="append", default=[], metavar="SPEC",
                   help="fault on the bench's frames, repeatable: KIND:TARGET[:key=val,...]@START+DURATION (sim_ecu/inject.py)")
    p.add_argument("--inject-file", action="append", default=[], type=Path, metavar="FILE",
                   help="YAML file with a top-level 'inject:' list of fault SPECs, repeatable")
    p.set_defaults(func=_cmd)
