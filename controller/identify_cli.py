"""canrig-identify-controller: identify the rig's frequency response matrix through the bus.

Controller side only: it knows the bus and the DBC. Per virtual actuation point L_fx it
excites f_x, then tau_y, with a multisine (optionally around the stabilising PIDs), records
x_m and theta_y, estimates G with its coherence, compares it with the rig's registered
model and writes JSON, CSV and Bode plots (and Fig. 13's g21 for several L_fx).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import replace
from pathlib import Path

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
from controller.config import ControllerConfig, load_controller_config
from controller.fidelity import fidelity_case
from controller.identification.config import IdentificationConfig, load_identification_config
from controller.identification.report import summary, write_csv
from controller.law import build_decoupler
from controller.identification.run import Identified, IdentificationFailed, config_at, identify
from controller.loop import Pacing

PROGRAM = "canrig-identify-controller"
log = logging.getLogger("canrig.identify")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROGRAM, description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="identification config (TOML), e.g. rigs/fine_stage/identify.toml")
    parser.add_argument("--pacing", choices=[p.value for p in Pacing], default="lockstep")
    parser.add_argument("--period", type=float, help="control period in s (overrides the config)")
    parser.add_argument("--model-delay", type=float, help="loop delay in s assumed by the model (overrides analysis_loop_delay_s)")
    parser.add_argument("--L-fx", dest="L_fx", type=float, nargs="+", help="actuation points to identify (overrides the config)")
    parser.add_argument("--periods", type=int, help="analysed multisine periods (overrides the config)")
    parser.add_argument("--settle-periods", type=int, help="discarded multisine periods (overrides the config)")
    loop = parser.add_mutually_exclusive_group()
    loop.add_argument("--closed-loop", dest="closed_loop", action="store_true", default=None, help="excite around the stabilising PIDs")
    loop.add_argument("--open-loop", dest="closed_loop", action="store_false", help="excite the plant directly")
    parser.add_argument("--out", default="results/identify", help="directory for JSON, CSV and PNG")
    parser.add_argument("--no-plots", action="store_true", help="write data only")
    parser.add_argument("--check", action="store_true", help="exit 1 if the model comparison fails its tolerance")
    parser.add_argument("--json", action="store_true", help="print the fidelity summary as one JSON object on stdout")
    add_bus_arguments(parser)
    return parser


def load(args: argparse.Namespace) -> tuple[ControllerConfig, IdentificationConfig]:
    config = load_controller_config(args.config, period_s=args.period)
    if args.model_delay is not None:
        config = replace(config, timing=replace(config.timing, analysis_loop_delay_s=args.model_delay))
    ident = load_identification_config(
        args.config, config, periods=args.periods, settle_periods=args.settle_periods,
        L_fx=args.L_fx, closed_loop=args.closed_loop,
    )
    for L_fx in ident.L_fx:  # an unreachable actuation point fails now, not mid-sweep
        build_decoupler(config_at(config, ident, L_fx))
    fidelity_case(ident.fidelity, config, ident.L_fx[0])
    return config, ident


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level, PROGRAM)
    stop = StopFlag()
    started = load_then_open_bus(PROGRAM, args, lambda: load(args))
    if isinstance(started, int):
        return started
    (config, ident), bus, where = started
    pacing = Pacing(args.pacing)
    log.info(
        "identifying %s on %s, %s pacing, %s, %d lines %g-%g Hz, L_fx = %s",
        config.path.name, where, pacing.value, "closed loop" if ident.closed_loop else "open loop",
        ident.freqs_hz.size, ident.freqs_hz[0], ident.freqs_hz[-1], ", ".join(f"{v:g}" for v in ident.L_fx),
    )
    stop.notifier.ready(f"identifying {config.path.parent.name} on {where}")
    cbus = ControllerBus(config, bus)
    try:
        identified = [identify(config, ident, cbus, pacing, L_fx, should_stop=stop) for L_fx in ident.L_fx]
    except IdentificationFailed as exc:
        return fail(PROGRAM, f"identification ended with {exc}", EXIT_RUN_FAILED)
    finally:
        stop.notifier.stopping()
        bus.shutdown()
    report = write_outputs(args, config, ident, pacing, identified, cbus)
    if args.json:
        print(json.dumps(report, sort_keys=True), flush=True)
    if args.check and not report["passed"]:
        return fail(PROGRAM, "identified response outside the model's tolerance: see fidelity in the results", EXIT_RUN_FAILED)
    return EXIT_OK


def write_outputs(
    args: argparse.Namespace, config: ControllerConfig, ident: IdentificationConfig, pacing: Pacing,
    identified: list[Identified], cbus: ControllerBus,
) -> dict:
    out = Path(args.out)
    entries, models = [], {}
    for item in identified:
        case = fidelity_case(ident.fidelity, config, item.L_fx)
        entry = summary(item.L_fx, item.response, case, item.gaps_filled)
        entries.append(entry)
        models[item.L_fx] = case.response
        write_csv(entry, out / f"frf_L_fx_{item.L_fx:.3f}.csv")
        if not args.no_plots:
            from controller.identification.plot import plot_bode  # matplotlib only when plots are asked for

            plot_bode(entry, case.response, f"fine stage through the bus, L_fx = {item.L_fx:g} m ({pacing.value})",
                      out / f"bode_L_fx_{item.L_fx:.3f}.png")
    if not args.no_plots and len(entries) > 1:
        from controller.identification.plot import plot_fig13

        plot_fig13(entries, models, out / "fig13_g21.png")
    report = {
        "pacing": pacing.value,
        "period_s": config.timing.period_s,
        "model_loop_delay_s": config.timing.analysis_loop_delay_s,
        "closed_loop": ident.closed_loop,
        "method": "multisine (Schroeder phases), Welch csd/coherence per period, G = T_ye T_ue^-1",
        "amplitudes_per_line": ident.amplitudes,
        "periods": {"settle": ident.settle_periods, "analysed": ident.periods, "length_s": ident.multisine_period_s},
        "fidelity": {f"{e['L_fx']:g}": e["fidelity"] for e in entries},
        "passed": all(e["fidelity"]["passed"] for e in entries),
        "frames": cbus.codec.stats.as_dict(),
        "incomplete_feedback_cycles": sum(r.timing.incomplete_feedback for item in identified for r in item.runs),
    }
    write_json(out / "identification.json", {**report, "runs": entries})
    return report


if __name__ == "__main__":
    sys.exit(main())
