"""canrig-contour-controller: the XY table's contouring controller (paper 003) as a daemon.

Connects, enables both feed drives over CiA 402, follows the circle with the configured
modules (servo only, + friction compensation, + cross-coupling, or both), disables the drives,
and writes the results (JSON): the actual contour error's IAE, ITAE and maximum from the
emulator's true positions, and the cycle-time and frame statistics every run reports.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

import numpy as np

from canwire.daemon import (
    EXIT_OK, EXIT_RUN_FAILED, StopFlag, add_bus_arguments, fail, load_then_open_bus, setup_logging, write_json,
)
from controller.bus_io import ControllerBus
from controller.rigs.xy_table.config import load_xy_controller_config, XYControllerConfig
from controller.rigs.xy_table.law import ContouringLaw
from controller.rigs.xy_table.metrics import contour_error, contour_metrics
from controller.rigs.xy_table.reference import circle_reference
from controller.loop import ControlLoop, Outcome, Pacing, RunResult
from controller.results import common_results, write_trace_csv

PROGRAM = "canrig controller"
log = logging.getLogger("canrig.contour")
SUCCESSFUL = (Outcome.COMPLETED, Outcome.STOPPED)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROGRAM, description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="e.g. rigs/xy_table/controller.toml")
    parser.add_argument("--pacing", choices=[p.value for p in Pacing], default="lockstep")
    parser.add_argument("--period", type=float, help="control period in s (overrides the config)")
    parser.add_argument("--feedrate", type=float, help="feedrate in m/min (overrides the config)")
    parser.add_argument("--alpha", type=float, help="friction compensation fraction, 0 = off (overrides)")
    parser.add_argument("--cross-coupling", choices=("on", "off"), help="overrides the config")
    parser.add_argument("--cross-coupling-factor", type=float, help="scale W_P, W_I, W_D (e.g. 1.5)")
    parser.add_argument("--results", help="write the results here (JSON)")
    parser.add_argument("--trace", help="write the closed-loop trace here (CSV)")
    parser.add_argument("--plot", help="write the contour error against the angle here (PNG)")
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
    (config, law), bus, where = started
    try:
        cbus = ControllerBus(config, bus)
        pacing = Pacing(args.pacing)
        log.info("contouring on %s, %s pacing: %s", where, pacing.value, law.design())
        loop = ControlLoop(config, cbus, law, circle_reference(config.scenario), pacing, should_stop=stop)
        stop.notifier.ready(f"contouring {config.path.parent.name} on {where}, {pacing.value}")
        run = loop.run()
        stop.notifier.stopping()
        results = build_contour_results(config, pacing, run, cbus, law)
        if args.results:
            write_json(args.results, results)
        if args.trace:
            write_trace_csv(run.trace, args.trace)
        if args.plot and "metrics" in results:
            from controller.rigs.xy_table.plot import plot_contour_error

            plot_contour_error(results, args.plot)
        if args.json:
            print(json.dumps(results, sort_keys=True), flush=True)
    finally:
        bus.shutdown()
    if run.outcome not in SUCCESSFUL:
        return fail(PROGRAM, f"run ended with {run.outcome.value}: {run.reason}", EXIT_RUN_FAILED)
    return EXIT_OK


def _load(args: argparse.Namespace) -> tuple[XYControllerConfig, ContouringLaw]:
    config = load_xy_controller_config(
        args.config, period_s=args.period, feedrate_m_min=args.feedrate, alpha=args.alpha,
        cross_coupling=None if args.cross_coupling is None else args.cross_coupling == "on",
        cross_coupling_factor=args.cross_coupling_factor,
    )
    return config, ContouringLaw(config)


def build_contour_results(
    config: XYControllerConfig, pacing: Pacing, run: RunResult, bus: ControllerBus, law: ContouringLaw
) -> dict:
    trace, scenario = run.trace, config.scenario
    t = np.asarray(trace.t)
    results = {
        "rig": "xy_table",
        **common_results(config, pacing, run, bus),
        "scenario": vars(scenario),
        "design": law.design(),
    }
    if trace.true and t.size:
        x, y = np.asarray(trace.true["x_m"], dtype=float), np.asarray(trace.true["y_m"], dtype=float)
        results["metrics"] = contour_metrics(t, x, y, scenario, config.timing.period_s)
        # The contour error against the reference's angle, for plots of the quadrant glitches.
        angle = np.degrees(np.minimum(t, scenario.duration_s) * scenario.feedrate_m_s / scenario.radius_m)
        results["contour_error_m"] = contour_error(x, y, scenario).tolist()
        results["angle_deg"] = angle.tolist()
    return results


if __name__ == "__main__":
    sys.exit(main())
