"""The fine stage's controller (paper 000) on a CAN bus: the 100 um step.

Connects (every node answers SYNC), enables the drives over CiA 402, runs the step
scenario closed loop, disables the drives, and writes the results (JSON) and a plot (PNG).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from canwire.daemon import (
    EXIT_OK,
    EXIT_RUN_FAILED,
    StopFlag,
    add_bus_arguments,
    fail,
    load_then_open_bus,
    setup_logging,
    write_json,
)
from controller.bus_io import ControllerBus
from controller.loop import ControlLoop, Outcome, Pacing, RunResult
from controller.results import write_trace_csv
from controller.rigs.fine_stage.config import DECOUPLING_MODES, ControllerConfig, load_controller_config
from controller.rigs.fine_stage.law import FineStageLaw, build_fine_stage_law, step_reference
from controller.rigs.fine_stage.results import build_results

PROGRAM = "canrig controller"
log = logging.getLogger("canrig.controller")
SUCCESSFUL = (Outcome.COMPLETED, Outcome.STOPPED)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROGRAM, description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="controller rig config (TOML), e.g. rigs/fine_stage/controller.toml")
    parser.add_argument("--pacing", choices=[p.value for p in Pacing], default="lockstep")
    parser.add_argument("--period", type=float, help="control period in s (overrides the config)")
    parser.add_argument("--L-fx", dest="L_fx", type=float, help="virtual actuation point in m (overrides the config)")
    parser.add_argument("--decoupling", choices=DECOUPLING_MODES, help="decoupling method (overrides the config)")
    parser.add_argument("--duration", type=float, help="scenario duration in s (overrides the config)")
    parser.add_argument("--results", help="write the results here (JSON)")
    parser.add_argument("--plot", help="write the step plot here (PNG)")
    parser.add_argument("--trace", help="write the closed-loop trace here (CSV, one row per cycle)")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object on stdout")
    add_bus_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level, PROGRAM)
    stop = StopFlag()
    started = load_then_open_bus(PROGRAM, args, lambda: _load(args))
    if isinstance(started, int):
        return started
    (config, law, design), bus, where = started
    try:
        cbus = ControllerBus(config, bus)
        pacing = Pacing(args.pacing)
        log.info(
            "controlling %s on %s, %s pacing, %s at L_fx = %.4g m",
            config.path.name, where, pacing.value, config.actuation.decoupling, config.actuation.L_fx,
        )
        loop = ControlLoop(config, cbus, law, step_reference(config.scenario), pacing, should_stop=stop)
        stop.notifier.ready(f"controlling {config.path.parent.name} on {where}, {pacing.value}")
        run = loop.run()
        stop.notifier.stopping()
        results = build_results(config, pacing, run, cbus, design)
        _write_outputs(args, config, run, results)
    finally:
        bus.shutdown()
    if run.outcome not in SUCCESSFUL:
        return fail(PROGRAM, f"run ended with {run.outcome.value}: {run.reason}", EXIT_RUN_FAILED)
    return EXIT_OK


def _load(args: argparse.Namespace) -> tuple[ControllerConfig, FineStageLaw, dict]:
    config = load_controller_config(
        args.config, period_s=args.period, L_fx=args.L_fx, decoupling=args.decoupling, duration_s=args.duration
    )
    return (config, *build_fine_stage_law(config))


def _write_outputs(args: argparse.Namespace, config: ControllerConfig, run: RunResult, results: dict) -> None:
    if args.results:
        write_json(args.results, results)
    if args.trace:
        write_trace_csv(run.trace, args.trace)
    if args.plot and run.trace.t:
        from controller.evaluation.plot import plot_step  # matplotlib only when a plot is asked for

        plot_step(run.trace, results, args.plot)  # title and metrics from the results
    if args.json:
        print(json.dumps(results, sort_keys=True), flush=True)


if __name__ == "__main__":
    sys.exit(main())
