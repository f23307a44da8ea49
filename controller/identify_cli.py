"""canrig-identify-controller: identify the rig's frequency response matrix through the bus.

Controller side only: it knows the bus and the DBC. The `rig` of the controller config it
extends says which rig (the fine stage if absent):
- fine stage: per virtual actuation point L_fx it excites f_x, then tau_y, with a multisine
  (optionally around the stabilising PIDs), records x_m and theta_y;
- XY table: per axis, a bias that keeps the axis sliding plus the multisine, records x_m, y_m.
It estimates G with its coherence, compares it with the rig's registered model and writes
JSON, CSV and Bode plots (and, for the fine stage, Fig. 13's g21 for several L_fx).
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
from canwire.config import ConfigError
from controller.bus_io import ControllerBus
from controller.config import BusMap, ControllerConfig, config_rig, load_controller_config
from controller.contouring.config import XYControllerConfig, load_xy_controller_config
from controller.contouring.identification import AxisIdentificationConfig, identify_axes, load_axis_identification_config
from controller.fidelity import fidelity_case
from controller.identification.config import (
    IdentificationConfig,
    ExcitationPlan,
    load_identification_config,
)
from controller.identification.report import summary, write_csv
from controller.identification.run import Identified, IdentificationFailed, config_at, identify
from controller.law import build_decoupler
from controller.loop import Pacing

PROGRAM = "canrig-identify-controller"
log = logging.getLogger("canrig.identify")

METHOD = {"multisine": "multisine (Schroeder phases)", "stepped_sine": "stepped sine, one line per dwell"}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROGRAM, description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="identification config (TOML), e.g. rigs/fine_stage/identify.toml")
    parser.add_argument("--pacing", choices=[p.value for p in Pacing], default="lockstep")
    parser.add_argument("--period", type=float, help="control period in s (overrides the config)")
    parser.add_argument("--model-delay", type=float, help="loop delay in s assumed by the model (overrides analysis_loop_delay_s)")
    parser.add_argument("--periods", type=int, help="analysed multisine periods (overrides the config)")
    parser.add_argument("--settle-periods", type=int, help="discarded multisine periods (overrides the config)")
    fine_stage = parser.add_argument_group("fine stage only")
    fine_stage.add_argument("--L-fx", dest="L_fx", type=float, nargs="+", help="actuation points to identify (overrides the config)")
    loop = fine_stage.add_mutually_exclusive_group()
    loop.add_argument("--closed-loop", dest="closed_loop", action="store_true", default=None, help="excite around the stabilising PIDs")
    loop.add_argument("--open-loop", dest="closed_loop", action="store_false", help="excite the plant directly")
    parser.add_argument("--out", default="results/identify", help="directory for JSON, CSV and PNG")
    parser.add_argument("--no-plots", action="store_true", help="write data only")
    parser.add_argument("--check", action="store_true", help="exit 1 if the model comparison fails its tolerance")
    parser.add_argument("--json", action="store_true", help="print the fidelity summary as one JSON object on stdout")
    add_bus_arguments(parser)
    return parser


def load(args: argparse.Namespace) -> tuple[str, BusMap, ExcitationPlan]:
    """(rig, its controller config, its identification config); every problem fails here, at start."""
    rig = config_rig(args.config)
    if rig == "xy_table":
        if args.L_fx is not None or args.closed_loop is not None:
            raise ConfigError(f"{args.config}: --L-fx and --closed-loop are for the fine stage, this is the {rig} rig")
        config = with_model_delay(load_xy_controller_config(args.config, period_s=args.period), args.model_delay)
        ident = load_axis_identification_config(args.config, config, periods=args.periods, settle_periods=args.settle_periods)
        fidelity_case(ident.fidelity, config, 0.0)
        return rig, config, ident
    config = with_model_delay(load_controller_config(args.config, period_s=args.period), args.model_delay)
    ident = load_identification_config(
        args.config, config, periods=args.periods, settle_periods=args.settle_periods,
        L_fx=args.L_fx, closed_loop=args.closed_loop,
    )
    for L_fx in ident.L_fx:  # an unreachable actuation point fails now, not mid-sweep
        build_decoupler(config_at(config, ident, L_fx))
    fidelity_case(ident.fidelity, config, ident.L_fx[0])
    return rig, config, ident


def with_model_delay(config: BusMap, delay_s: float | None) -> BusMap:
    return config if delay_s is None else replace(config, timing=replace(config.timing, analysis_loop_delay_s=delay_s))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level, PROGRAM)
    stop = StopFlag()
    started = load_then_open_bus(PROGRAM, args, lambda: load(args))
    if isinstance(started, int):
        return started
    (rig, config, ident), bus, where = started
    pacing = Pacing(args.pacing)
    log.info("identifying %s on %s, %s pacing, %d lines %g-%g Hz", config.path.name, where, pacing.value,
             ident.freqs_hz.size, ident.freqs_hz[0], ident.freqs_hz[-1])
    stop.notifier.ready(f"identifying {config.path.parent.name} on {where}")
    cbus = ControllerBus(config, bus)
    try:
        if rig == "xy_table":
            travel = ", ".join(f"{axis} {1e3 * metres:.0f} mm" for axis, metres in ident.travel_m(config).items())
            log.info("each axis slides in its experiment: %s", travel)
            identified = [identify_axes(config, ident, cbus, pacing, should_stop=stop)]
        else:
            log.info("%s, L_fx = %s", "closed loop" if ident.closed_loop else "open loop", ", ".join(f"{v:g}" for v in ident.L_fx))
            identified = [identify(config, ident, cbus, pacing, L_fx, should_stop=stop) for L_fx in ident.L_fx]
    except IdentificationFailed as exc:
        return fail(PROGRAM, f"identification ended with {exc}", EXIT_RUN_FAILED)
    finally:
        stop.notifier.stopping()
        bus.shutdown()
    write = write_axis_outputs if rig == "xy_table" else write_outputs
    report = write(args, config, ident, pacing, identified, cbus)
    if args.json:
        print(json.dumps(report, sort_keys=True), flush=True)
    if args.check and not report["passed"]:
        return fail(PROGRAM, "identified response outside the model's tolerance: see fidelity in the results", EXIT_RUN_FAILED)
    return EXIT_OK


def write_outputs(
    args: argparse.Namespace, config: ControllerConfig, ident: IdentificationConfig, pacing: Pacing,
    identified: list[Identified], cbus: ControllerBus,
) -> dict:
    """The fine stage: per L_fx a CSV and a Bode plot, and Fig. 13 over all of them."""
    out = Path(args.out)
    entries, models = [], {}
    for item in identified:
        L_fx = item.operating_point
        case = fidelity_case(ident.fidelity, config, L_fx)
        entry = summary(item.response, case, item.gaps_filled, L_fx=L_fx)
        entries.append(entry)
        models[L_fx] = case.response
        write_csv(entry, out / f"frf_L_fx_{L_fx:.3f}.csv")
        if not args.no_plots:
            from controller.identification.plot import plot_bode  # matplotlib only when plots are asked for

            plot_bode(entry, case, f"fine stage through the bus, L_fx = {L_fx:g} m ({pacing.value})",
                      out / f"bode_L_fx_{L_fx:.3f}.png")
    if not args.no_plots and len(entries) > 1:
        from controller.identification.plot import plot_fig13

        plot_fig13(entries, models, out / "fig13_g21.png")
    report = {
        **common_report(config, ident, pacing, identified, cbus),
        "closed_loop": ident.closed_loop,
        "fidelity": {f"{e['L_fx']:g}": e["fidelity"] for e in entries},
        "passed": all(e["fidelity"]["passed"] for e in entries),
    }
    write_json(out / "identification.json", {**report, "runs": entries})
    return report


def write_axis_outputs(
    args: argparse.Namespace, config: XYControllerConfig, ident: AxisIdentificationConfig, pacing: Pacing,
    identified: list[Identified], cbus: ControllerBus,
) -> dict:
    """The XY table: one CSV and one Bode plot of both axes."""
    out = Path(args.out)
    (item,) = identified
    case = fidelity_case(ident.fidelity, config, item.operating_point)
    entry = summary(item.response, case, item.gaps_filled, bias_pwm=ident.bias)
    write_csv(entry, out / "frf_axes.csv")
    if not args.no_plots:
        from controller.identification.plot import plot_bode

        bias = ", ".join(f"{drive} {value:g}" for drive, value in ident.bias.items())
        plot_bode(entry, case, f"XY table axes through the bus, sliding at bias {bias} PWM# ({pacing.value})",
                  out / "bode_axes.png")
    report = {
        **common_report(config, ident, pacing, identified, cbus),
        "bias_pwm": ident.bias,
        "travel_m": ident.travel_m(config),
        "fidelity": entry["fidelity"],
        "passed": entry["fidelity"]["passed"],
    }
    write_json(out / "identification.json", {**report, "runs": [entry]})
    return report


def common_report(
    config: BusMap, ident: ExcitationPlan, pacing: Pacing, identified: list[Identified], cbus: ControllerBus
) -> dict:
    return {
        "pacing": pacing.value,
        "period_s": config.timing.period_s,
        "model_loop_delay_s": config.timing.analysis_loop_delay_s,
        "excitation": ident.kind,
        "method": f"{METHOD[ident.kind]}, Welch csd/coherence per segment, G = T_ye T_ue^-1",
        "amplitudes_per_line": ident.amplitudes,
        "periods": {"settle": ident.settle_periods, "analysed": ident.periods, "length_s": ident.multisine_period_s},
        "frames": cbus.codec.stats.as_dict(),
        "incomplete_feedback_cycles": sum(r.timing.incomplete_feedback for item in identified for r in item.runs),
    }


if __name__ == "__main__":
    sys.exit(main())
