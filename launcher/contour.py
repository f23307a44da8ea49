"""canrig run contour: paper 003's four control configurations on the circle, as two processes each.

For each feedrate it runs the servo alone, with friction compensation (alpha 0.5 and 0.8), with
cross-coupling (nominal and +50 % gains) and with both, each as a fresh emulator + controller
daemon pair (the table compares runs from the same rest position) with one `circle` job
requested over the bus, then writes the table of IAE / ITAE and the performance factors
P = metric / metric(servo only), with P_cc * P_fc beside P_cc,fc (the paper's claim is that they
are close), and plots the contour error around the circle for the four configurations.
It imports neither side.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from canwire.bus import LEAN_INTERFACE
from canwire.daemon import positive
from launcher.host import HostError, bus_arguments, env, output_directory, run_one_job

RIG_DIR = Path(__file__).resolve().parent.parent / "rigs" / "xy_table"
FEEDRATES_M_MIN = (0.88, 1.94)  # low and high, reconstructed (rigs/xy_table/controller.toml)
ALPHAS = (0.5, 0.8)
CROSS_COUPLING_FACTORS = (1.0, 1.5)
METRICS = ("iae_m_s", "itae_m_s2")
JOB_TIMEOUT_S = 600.0


@dataclass(frozen=True)
class Configuration:
    alpha: float  # 0: no friction compensation
    cross_coupling_factor: float | None  # None: no cross-coupling

    @property
    def name(self) -> str:
        parts = ([f"cc{self.cross_coupling_factor:g}"] if self.cross_coupling_factor else []) + (
            [f"fc{self.alpha:g}"] if self.alpha else [])
        return "+".join(parts) or "servo"

    def parameters(self, feedrate: float) -> dict[str, float]:
        """The circle job's parameters (cross_coupling 0 = off)."""
        return {"feedrate": feedrate, "alpha": self.alpha, "cross_coupling": self.cross_coupling_factor or 0.0}


def configurations() -> list[Configuration]:
    runs = [Configuration(0.0, None)]
    runs += [Configuration(alpha, None) for alpha in ALPHAS]
    runs += [Configuration(0.0, factor) for factor in CROSS_COUPLING_FACTORS]
    runs += [Configuration(alpha, factor) for alpha in ALPHAS for factor in CROSS_COUPLING_FACTORS]
    return runs


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canrig run contour", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=output_directory, default="results/contour", help="directory for the table, plots and logs")
    parser.add_argument("--feedrates", type=float, nargs="+", default=list(FEEDRATES_M_MIN), help="m/min")
    parser.add_argument("--emulator-config", default=str(RIG_DIR / "emulator.toml"))
    parser.add_argument("--controller-config", default=str(RIG_DIR / "controller.toml"))
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--pacing", choices=("lockstep", "realtime"), default="lockstep", help="default: %(default)s")
    parser.add_argument("--period", type=positive, help="control period in s (both daemons)")
    parser.add_argument("-i", "--interface", default=LEAN_INTERFACE, help="default: %(default)s")
    parser.add_argument("-c", "--channel", help="bus channel (default: a fresh one per pair of daemons)")
    return parser


def run_configuration(args: argparse.Namespace, feedrate: float, configuration: Configuration, out: Path) -> dict:
    tag = f"{feedrate:g}_{configuration.name}"
    common = ["--pacing", args.pacing] + (["--period", str(args.period)] if args.period is not None else [])
    emulator_args = ["--config", args.emulator_config, *common]
    try:
        results, _status = run_one_job(out, tag, emulator_args, args.controller_config, common,
                                       bus_arguments(args.interface, args.channel), "circle", JOB_TIMEOUT_S,
                                       **configuration.parameters(feedrate))
    except HostError as exc:
        raise SystemExit(f"canrig run contour: {tag}: {exc}") from None
    run_file(out, feedrate, configuration).write_text(json.dumps(results, indent=2) + "\n")
    return results


def performance_table(results: dict[str, dict]) -> list[dict]:
    """Rows per (alpha, cross-coupling factor): P_cc, P_fc, P_cc,fc and P_cc * P_fc per metric."""
    base = results["servo"]["metrics"]
    rows = []
    for alpha in ALPHAS:
        for factor in CROSS_COUPLING_FACTORS:
            names = {"cc": Configuration(0.0, factor).name, "fc": Configuration(alpha, None).name,
                     "cc,fc": Configuration(alpha, factor).name}
            row = {"alpha": alpha, "cross_coupling_factor": factor}
            for metric in METRICS:
                p = {k: results[name]["metrics"][metric] / base[metric] for k, name in names.items()}
                row[metric] = {**{f"P_{k}": v for k, v in p.items()}, "P_cc*P_fc": p["cc"] * p["fc"]}
            rows.append(row)
    return rows


def markdown(table: dict) -> str:
    lines = ["| feedrate [m/min] | alpha | cc gain | metric | P_cc | P_fc | P_cc,fc | P_cc * P_fc |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for feedrate, entry in table.items():
        for row in entry["performance"]:
            for metric in METRICS:
                p = row[metric]
                lines.append(f"| {feedrate} | {row['alpha']:g} | x{row['cross_coupling_factor']:g} | {metric.split('_')[0].upper()} "
                             f"| {p['P_cc']:.3f} | {p['P_fc']:.3f} | {p['P_cc,fc']:.3f} | {p['P_cc*P_fc']:.3f} |")
    return "\n".join(lines) + "\n"


def run_file(out: Path, feedrate: float, configuration: Configuration) -> Path:
    """Where one run's results (the circle job's results.json) are kept."""
    return out / f"run_{feedrate:g}_{configuration.name}.json"


def plot_contour_errors(out: Path, feedrate: float, path: Path) -> None:
    """Every configuration's contour error at one feedrate, drawn by the XY table's plot module
    in a process of its own (this launcher imports neither side) from the runs' JSON."""
    runs = [a for c in configurations()
            for a in ("--run", f"{c.alpha:g}", f"{c.cross_coupling_factor or 0:g}", str(run_file(out, feedrate, c)))]
    subprocess.run([sys.executable, "-m", "controller.rigs.xy_table.plot", "--out", str(path), *runs], check=True, env=env())


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = {}
    for feedrate in args.feedrates:
        results = {}
        for configuration in configurations():
            print(f"canrig-contour: {feedrate:g} m/min, {configuration.name}", file=sys.stderr, flush=True)
            results[configuration.name] = run_configuration(args, feedrate, configuration, out)
        table[f"{feedrate:g}"] = {
            "metrics": {name: r["metrics"] for name, r in results.items()},
            "performance": performance_table(results),
        }
        if not args.no_plots:
            plot_contour_errors(out, feedrate, out / f"contour_error_{feedrate:g}.png")
    (out / "contour_table.json").write_text(json.dumps(table, indent=2) + "\n")
    (out / "contour_table.md").write_text(markdown(table))
    print(markdown(table), end="")
    runs = len(args.feedrates) * len(configurations())
    print(f"canrig run contour: {runs} circles, table written to {out / 'contour_table.md'}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
