"""canrig-friction-id-controller: identify the XY table's stiction and Coulomb friction
through the bus, per axis and direction, from encoder motion alone (paper 003's procedure).

Writes JSON: per axis and direction the identified stiction, Coulomb level and axis gain, the
steady-state velocities they come from, and the controller's configured model beside them.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import asdict, replace

import numpy as np

from canwire.daemon import (
    EXIT_OK, EXIT_RUN_FAILED, StopFlag, add_bus_arguments, fail, load_then_open_bus, setup_logging, write_json,
)
from controller.bus_io import ControllerBus
from controller.rigs.xy_table.config import AXES, load_xy_controller_config, signal_scale, XYControllerConfig
from controller.rigs.xy_table.friction_id import BreakAwayThenSteps, FrictionExperiment, identify_from_trace
from controller.loop import ControlLoop, Outcome, Pacing

PROGRAM = "python -m controller.rigs.xy_table.friction_id_cli"
log = logging.getLogger("canrig.friction_id")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROGRAM, description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="e.g. rigs/xy_table/controller.toml")
    parser.add_argument("--pacing", choices=[p.value for p in Pacing], default="lockstep")
    parser.add_argument("--results", help="write the results here (JSON)")
    parser.add_argument("--plot", help="write the measured velocities and the fitted lines here (PNG)")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object on stdout")
    add_bus_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level, PROGRAM)
    stop = StopFlag()
    started = load_then_open_bus(PROGRAM, args, lambda: load_xy_controller_config(args.config))
    if isinstance(started, int):
        return started
    config, bus, where = started
    stop.notifier.ready(f"identifying friction of {config.path.parent.name} on {where}")
    experiment = FrictionExperiment()
    try:
        identified = identify_all(config, ControllerBus(config, bus), Pacing(args.pacing), stop, experiment)
    except RuntimeError as exc:
        return fail(PROGRAM, str(exc), EXIT_RUN_FAILED)
    finally:
        stop.notifier.stopping()
        bus.shutdown()
    results = {"pacing": args.pacing, "identified": identified, "model": model_levels(config),
               "experiment": asdict(experiment)}  # the commands the velocities were measured at
    if args.results:
        write_json(args.results, results)
    if args.plot:
        from controller.rigs.xy_table.plot import plot_friction_id  # matplotlib only when a plot is asked for

        plot_friction_id(results, args.plot)
    if args.json:
        print(json.dumps(results, sort_keys=True), flush=True)
    return EXIT_OK


def identify_all(
    config: XYControllerConfig, cbus: ControllerBus, pacing: Pacing, stop: StopFlag,
    experiment: FrictionExperiment = FrictionExperiment(),
) -> list[dict]:
    run_config = replace(config, scenario=replace(config.scenario, duration_s=experiment.duration_s()))
    count_m = {axis: signal_scale(config, config.sensors[pos].message, config.sensors[pos].signal)
               for axis, (pos, _) in AXES.items()}
    command_step = {axis: signal_scale(config, config.drives[drive].command_message, config.drives[drive].setpoint_signal)
                    for axis, (_, drive) in AXES.items()}
    identified = []
    for axis in AXES:
        for direction in (1, -1):
            log.info("axis %s, direction %+d: ramp to break-away, then %d steps", axis, direction, len(experiment.step_levels))
            law = BreakAwayThenSteps(axis, direction, experiment, count_m[axis], command_step[axis])
            run = ControlLoop(run_config, cbus, law, lambda t: {}, pacing, should_stop=stop).run()
            if run.outcome is not Outcome.COMPLETED:
                raise RuntimeError(f"axis {axis} {direction:+d}: run ended with {run.outcome.value}: {run.reason}")
            position = np.asarray(run.trace.measured[AXES[axis][0]], dtype=float)
            try:
                result = identify_from_trace(axis, direction, law, np.asarray(run.trace.t), position, experiment)
            except ValueError as exc:
                raise RuntimeError(str(exc)) from None
            log.info("axis %s %+d: stiction %.2f, Coulomb %.2f PWM#, K %.4g (m/s)/PWM#",
                     axis, direction, result.stiction, result.coulomb, result.gain)
            identified.append(asdict(result))
    return identified


def model_levels(config: XYControllerConfig) -> dict:
    """The levels the controller's config holds, to read the identified ones against."""
    return {axis: {"gain": m.gain, **asdict(m.friction)} for axis, m in config.axes.items()}


if __name__ == "__main__":
    sys.exit(main())
