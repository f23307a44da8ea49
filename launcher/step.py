"""canrig run step: the fine-stage step at each virtual actuation point L_fx, as two processes.

For each L_fx it starts an emulator and a controller daemon on a bus of their own (a fresh
lean-bus channel unless told otherwise), requests the `step` job over the bus,
waits for its status, collects its results, stops both daemons with SIGTERM, and prints one
JSON summary and a one-line verdict per L_fx. One pair per L_fx: the README's figures are each
from a fresh plant. It imports neither side.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from canwire.bus import LEAN_INTERFACE
from canwire.daemon import finite_non_negative
from launcher.host import HostError, add_pacing_options, bus_arguments, keep_plot_and_trace, output_directory, pacing_arguments, run_one_job

RIG_DIR = Path(__file__).resolve().parent.parent / "rigs" / "fine_stage"
PAPER_L_FX = (0.0, 0.033, 0.051)  # CoR-driven, between, CoG-driven (paper 000, section 5)
JOB_TIMEOUT_S = 600.0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canrig run step", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=output_directory, default="results", help="directory for results, plots and logs (default: %(default)s)")
    add_pacing_options(parser)
    parser.add_argument("--L-fx", dest="L_fx", type=float, nargs="+", default=list(PAPER_L_FX), help="m (default: %(default)s)")
    parser.add_argument("--decoupling", choices=("config", "thrust_distribution", "precompensator"), default="config")
    parser.add_argument("--amplitude", type=float, default=0.0, help="step in m (default: the config's step_m)")
    parser.add_argument("--duration", type=float, default=0.0, help="s (default: the config's duration_s)")
    parser.add_argument("--command-delay", type=finite_non_negative, help="lockstep: emulator's command delay after SYNC, s")
    parser.add_argument("--faults", help="the emulator plays this fault schedule (README \"Fault injection\")")
    parser.add_argument("--emulator-config", default=str(RIG_DIR / "emulator.toml"))
    parser.add_argument("--controller-config", default=str(RIG_DIR / "controller.toml"))
    parser.add_argument("-i", "--interface", default=LEAN_INTERFACE, help="default: %(default)s")
    parser.add_argument("-c", "--channel", help="bus channel (default: a fresh one per pair of daemons)")
    return parser


def run_one(args: argparse.Namespace, L_fx: float, out: Path) -> dict:
    """One emulator + controller pair for one L_fx; the step job's results."""
    tag = f"L_fx_{L_fx:.3f}"
    common = pacing_arguments(args)
    emulator_args = ["--config", args.emulator_config, *common, "--results", str(out / f"emulator_{tag}.json")]
    if args.command_delay is not None:
        emulator_args += ["--command-delay", str(args.command_delay)]
    if args.faults:
        emulator_args += ["--faults", args.faults]
    try:
        results, _status = run_one_job(out, tag, emulator_args, args.controller_config, common,
                                       bus_arguments(args.interface, args.channel), "step", JOB_TIMEOUT_S,
                                       amplitude=args.amplitude, L_fx=L_fx, decoupling=args.decoupling, duration=args.duration)
    except HostError as exc:
        raise SystemExit(f"canrig run step: L_fx = {L_fx}: {exc}") from None
    (out / f"step_{tag}.json").write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    keep_plot_and_trace(results, out, f"step_{tag}")
    return results


def summarise(results: list[dict]) -> dict:
    rows = []
    for r in results:
        m = r["metrics"]["true"] or r["metrics"]["measured"]
        rows.append({
            "L_fx": r["L_fx"],
            "thrust_ratio_a": r["design"]["thrust_ratio_a"],
            "x_overshoot_percent": m["x"]["overshoot_percent"],
            "x_settling_time_s": m["x"]["settling_time_s"],
            "theta_y_peak_rad": m["theta_y"]["peak_rad"],
            "theta_y_settling_time_s": m["theta_y"]["settling_time_s"],
            "bus_load_percent": r["bus_load"]["percent"],
            "frame_errors": r["frames"]["errors_total"],
            "outcome": r["outcome"],
            "verdict": r["verdict"],
        })
    return {"scenario": "fine_stage_step_100um", "pacing": results[0]["pacing"], "runs": rows}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = [run_one(args, L_fx, out) for L_fx in args.L_fx]
    summary = summarise(results)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    for r in results:
        print(f"canrig run step: {r['verdict']}", file=sys.stderr, flush=True)
    return 0 if all(r["passed"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
