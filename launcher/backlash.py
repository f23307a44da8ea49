"""canrig run backlash: paper 001's four cases, free motion and contact, each with the
conventional configuration (one slave motor, no twist) and the proposed one (two slave motors
with twist control), as two processes each.

Each case is a fresh emulator + controller daemon pair on a bus of its own with one
`teleoperate` job requested over the bus; the operator (the emulator's hand model) moves the
master on a sinusoid. It prints the table the README quotes (the backlash error master - N x
output over the last operator cycle, the master-slave tracking error, the action-reaction
residual, whether each gear train stayed engaged, the torque peaks) and keeps each case's
results, plot and trace. It imports neither side.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from canwire.bus import LEAN_INTERFACE
from canwire.daemon import finite_non_negative, positive
from launcher.host import HostError, bus_arguments, keep_plot_and_trace, output_directory, run_one_job

RIG_DIR = Path(__file__).resolve().parent.parent / "rigs" / "backlash_pair"
JOB_TIMEOUT_S = 900.0


@dataclass(frozen=True)
class Case:
    environment: str  # "free" or "contact"
    configuration: str  # "conventional" or "proposed"

    @property
    def name(self) -> str:
        return f"{self.environment}_{self.configuration}"

    def emulator_config(self) -> Path:
        """emulator.toml (proposed, free) and its siblings, as rigs/backlash_pair names them."""
        parts = ["emulator"] + (["conventional"] if self.configuration == "conventional" else [])
        parts += ["contact"] if self.environment == "contact" else []
        return RIG_DIR / ("_".join(parts) + ".toml")

    def controller_config(self) -> Path:
        return RIG_DIR / ("controller_conventional.toml" if self.configuration == "conventional" else "controller.toml")


CASES = tuple(Case(environment, configuration) for environment in ("free", "contact")
              for configuration in ("conventional", "proposed"))


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """What `backlash` and `backlash-sweep` share."""
    parser.add_argument("--duration", type=finite_non_negative, default=0.0, help="s per case (default: the config's)")
    parser.add_argument("--pacing", choices=("lockstep", "realtime"), default="lockstep", help="default: %(default)s")
    parser.add_argument("-i", "--interface", default=LEAN_INTERFACE, help="default: %(default)s")
    parser.add_argument("-c", "--channel", help="bus channel (default: a fresh one per pair of daemons)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canrig run backlash", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=output_directory, default="results/backlash", help="directory for the table, plots and logs")
    parser.add_argument("--cases", nargs="+", choices=[c.name for c in CASES], default=[c.name for c in CASES])
    parser.add_argument("--period", type=positive, help="control period in s (both daemons)")
    parser.add_argument("--command-delay", type=finite_non_negative, help="lockstep: the emulator's command delay after SYNC, s")
    add_run_arguments(parser)
    return parser


def run_case(args: argparse.Namespace, case: Case, out: Path, tag: str, period_s: float | None,
             command_delay_s: float | None) -> dict:
    """One daemon pair, one teleoperate job: its results (results.json of the job's folder)."""
    common = ["--pacing", args.pacing] + (["--period", repr(period_s)] if period_s is not None else [])
    emulator_args = ["--config", str(case.emulator_config()), *common]
    if command_delay_s is not None:
        emulator_args += ["--command-delay", repr(command_delay_s)]
    results, _status = run_one_job(out, tag, emulator_args, case.controller_config(), common,
                                   bus_arguments(args.interface, args.channel), "teleoperate", JOB_TIMEOUT_S,
                                   duration=args.duration)
    return results


def table_row(case: Case, results: dict) -> dict:
    m = results.get("metrics")
    row = {"case": case.name, "environment": case.environment, "configuration": case.configuration,
           "outcome": results["outcome"], "passed": results["passed"]}
    if m:
        row.update({
            "backlash_error_peak_rad": m["backlash_error_rad"]["peak"],
            "backlash_error_rms_rad": m["backlash_error_rad"]["rms"],
            "tracking_error_peak_rad": m["tracking_error_rad"]["peak"],
            "operator_torque_rms_nm": m["master_reaction_nm"]["rms"],
            "residual_rms_nm": m["action_reaction_residual_nm"]["rms"],
            "residual_in_band_rms_nm": m["action_reaction_residual_in_band_nm"]["rms"],
            "trains_engaged": [g["engaged_throughout"] for g in m["gears"].values()],
            "trains_free_fraction": [g["free_fraction"] for g in m["gears"].values()],
            "motor_torque_peak_nm": m["motor_torque_peak_nm"],
            "wall_torque_peak_nm": m["wall_torque_peak_nm"],
        })
    return row


def markdown(rows: list[dict]) -> str:
    lines = ["| case | backlash error peak / rms [rad] | tracking peak [rad] | operator torque rms [mN m] "
             "| action-reaction residual rms, in band / all [mN m] | gear trains engaged (free time) "
             "| motor torque peaks [mN m] | wall torque peak [N m] |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        if "backlash_error_peak_rad" not in r:
            lines.append(f"| {r['case']} | no metrics ({r['outcome']}) | | | | | | |")
            continue
        trains = ", ".join("yes" if e else f"no ({f:.0%})" for e, f in zip(r["trains_engaged"], r["trains_free_fraction"]))
        torques = ", ".join(f"{role} {1e3 * v:.1f}" for role, v in r["motor_torque_peak_nm"].items())
        lines.append(f"| {r['case'].replace('_', ', ')} | {r['backlash_error_peak_rad']:.3f} / {r['backlash_error_rms_rad']:.3f} "
                     f"| {r['tracking_error_peak_rad']:.3f} | {1e3 * r['operator_torque_rms_nm']:.2f} "
                     f"| {1e3 * r['residual_in_band_rms_nm']:.2f} / {1e3 * r['residual_rms_nm']:.2f} "
                     f"| {trains} | {torques} | {r['wall_torque_peak_nm']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for case in (c for c in CASES if c.name in args.cases):
        print(f"canrig run backlash: {case.name.replace('_', ', ')}", file=sys.stderr, flush=True)
        try:
            results = run_case(args, case, out, case.name, args.period, args.command_delay)
        except HostError as exc:
            raise SystemExit(f"canrig run backlash: {case.name}: {exc}") from None
        (out / f"{case.name}.json").write_text(json.dumps(results, indent=2) + "\n")
        keep_plot_and_trace(results, out, case.name)
        rows.append(table_row(case, results))
        print(f"canrig run backlash: {results['verdict']}", file=sys.stderr, flush=True)
    (out / "backlash_table.json").write_text(json.dumps(rows, indent=2) + "\n")
    (out / "backlash_table.md").write_text(markdown(rows))
    print(markdown(rows), end="")
    return 0 if all(r["passed"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
