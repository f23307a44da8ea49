"""canrig-identify-controller: identify a rig's frequency response matrix through the bus.

Controller side only: it knows the bus and the DBC. The `rig` of the controller config that the
identification config extends says which rig (the fine stage if absent), and that rig's
experiments run: the fine stage excites f_x, then tau_y, per virtual actuation point L_fx
(optionally around the stabilising PIDs); the XY table gives each axis a bias that keeps it
sliding plus the multisine. It estimates G with its coherence, compares it with the rig's
registered model and writes JSON, CSV and Bode plots.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from canwire.config import ConfigError
from canwire.daemon import (
    EXIT_OK,
    EXIT_RUN_FAILED,
    StopFlag,
    add_bus_arguments,
    fail,
    load_then_open_bus,
    positive,
    setup_logging,
)
from controller.bus_io import ControllerBus
from controller.config import BusMap
from controller.identification.config import ExcitationPlan
from controller.identification.run import IdentificationFailed
from controller.loop import Pacing
from controller.rig import ControllerRig
from controller.rigs import RIGS, config_rig

PROGRAM = "canrig identify"
log = logging.getLogger("canrig.identify")


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, tuple[str, ...]]]:
    """The parser, and per rig the dests of its own flags."""
    parser = argparse.ArgumentParser(prog=PROGRAM, description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="identification config (TOML), e.g. rigs/fine_stage/identify.toml")
    parser.add_argument("--pacing", choices=[p.value for p in Pacing], default="lockstep", help="default: %(default)s")
    parser.add_argument("--period", type=positive, help="control period in s (overrides the config)")
    parser.add_argument("--model-delay", type=float, help="loop delay in s assumed by the model (overrides analysis_loop_delay_s)")
    parser.add_argument("--periods", type=int, help="analysed multisine periods (overrides the config)")
    parser.add_argument("--settle-periods", type=int, help="discarded multisine periods (overrides the config)")
    rig_flags = {name: rig.identification.add_arguments(parser) for name, rig in RIGS.items()}
    parser.add_argument("--out", default="results/identify", help="directory for JSON, CSV and PNG (default: %(default)s)")
    parser.add_argument("--no-plots", action="store_true", help="write data only")
    parser.add_argument("--check", action="store_true", help="exit 1 if the model comparison fails its tolerance")
    parser.add_argument("--json", action="store_true", help="print the fidelity summary as one JSON object on stdout")
    add_bus_arguments(parser)
    return parser, rig_flags


def load(args: argparse.Namespace, rig_flags: dict[str, tuple[str, ...]]) -> tuple[ControllerRig, BusMap, ExcitationPlan]:
    """(the rig, its controller config, its identification config); every problem fails here, at start."""
    rig = RIGS[config_rig(args.config)]
    for name, dests in rig_flags.items():
        given = ["--" + dest.replace("_", "-") for dest in dests if name != rig.name and getattr(args, dest) is not None]
        if given:
            raise ConfigError(f"{args.config}: {' and '.join(given)} for the {RIGS[name].title}, this is the {rig.title}")
    return (rig, *rig.identification.load(args))


def main(argv: list[str] | None = None) -> int:
    parser, rig_flags = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.log_level, PROGRAM)
    stop = StopFlag()
    started = load_then_open_bus(PROGRAM, args, lambda: load(args, rig_flags))
    if isinstance(started, int):
        return started
    (rig, config, ident), bus, where = started
    pacing = Pacing(args.pacing)
    log.info("identifying %s on %s, %s pacing, %d lines %g-%g Hz", config.path.name, where, pacing.value,
             ident.freqs_hz.size, ident.freqs_hz[0], ident.freqs_hz[-1])
    log.info("%s: %s", rig.title, rig.identification.describe(config, ident))
    stop.notifier.ready(f"identifying {config.path.parent.name} on {where}")
    cbus = ControllerBus(config, bus)
    try:
        identified = rig.identification.run(config, ident, cbus, pacing, stop)
    except IdentificationFailed as exc:
        return fail(PROGRAM, f"identification ended with {exc}", EXIT_RUN_FAILED)
    finally:
        stop.notifier.stopping()
        bus.shutdown()
    report = rig.identification.write(args, config, ident, pacing, identified, cbus)
    if args.json:
        print(json.dumps(report, sort_keys=True), flush=True)
    if args.check and not report["passed"]:
        return fail(PROGRAM, "identified response outside the model's tolerance: see fidelity in the results", EXIT_RUN_FAILED)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
