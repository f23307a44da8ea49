"""canrig run backlash-sweep: where each configuration of the backlash pair loses stability as
the bus adds command delay (0 to 4 periods, through the emulator's lockstep delay) and as the
control period grows (0.5, 1, 2 ms).

Each point is a fresh daemon pair with one `teleoperate` job in free motion (`canrig run
backlash`'s case), conventional and proposed. The controller is left as configured: its
observers assume the one period of delay its config states, as a controller tuned for one bus
would be put on another. A point holds when the job completed, the master-slave tracking error
over the steady operator cycle stayed under HELD_TRACKING_RAD and no drive sat at its torque
limit; the table gives the figures either way. It imports neither side.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from launcher.backlash import CASES, Case, add_run_arguments, run_case
from launcher.host import HostError, output_directory

PERIODS_S = (0.0005, 0.001, 0.002)
DELAYS_PERIODS = (0, 1, 2, 3, 4)
HELD_TRACKING_RAD = 0.3  # a tenth of the operator's 3 rad: beyond it the slave no longer follows


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canrig run backlash-sweep", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=output_directory, default="results/backlash_sweep", help="directory for the table and each point's logs")
    parser.add_argument("--periods", type=float, nargs="+", default=list(PERIODS_S), help="control periods, s")
    parser.add_argument("--delays", type=int, nargs="+", default=list(DELAYS_PERIODS), help="command delays, periods")
    parser.add_argument("--configurations", nargs="+", choices=("conventional", "proposed"), default=["conventional", "proposed"])
    add_run_arguments(parser)
    return parser


def point(args: argparse.Namespace, case: Case, period_s: float, delay: int, out: Path) -> dict:
    tag = f"{case.configuration}_T{period_s * 1e3:g}ms_d{delay}"
    row = {"configuration": case.configuration, "period_s": period_s, "delay_periods": delay}
    try:
        results = run_case(args, case, out, tag, period_s, delay * period_s)
    except HostError as exc:
        return {**row, "held": False, "failure": str(exc)}
    m = results.get("metrics")
    if not m:
        return {**row, "held": False, "failure": f"no metrics ({results['outcome']}: {results.get('reason', '')})"}
    # a point at the drives' limit is saturated, not controlled
    saturated = max(m["motor_torque_peak_nm"].values()) >= results["design"]["command_limit_nm"] - 1e-9
    tracking = m["tracking_error_rad"]["peak"]
    return {**row, "held": results["outcome"] == "completed" and tracking < HELD_TRACKING_RAD and not saturated,
            "tracking_error_peak_rad": tracking, "backlash_error_peak_rad": m["backlash_error_rad"]["peak"],
            "saturated": saturated, "trains_engaged": [g["engaged_throughout"] for g in m["gears"].values()]}


def markdown(rows: list[dict], periods: list[float], delays: list[int]) -> str:
    """One line per configuration and period, one column per delay: the backlash error peak, or
    where it lost hold, why."""
    lines = ["| configuration | period | " + " | ".join(f"delay {d}" for d in delays) + " |",
             "| --- | --- | " + " | ".join("---" for _ in delays) + " |"]
    for configuration in dict.fromkeys(r["configuration"] for r in rows):
        for period in periods:
            cells = []
            for delay in delays:
                r = next(r for r in rows if (r["configuration"], r["period_s"], r["delay_periods"]) == (configuration, period, delay))
                cells.append(cell(r))
            lines.append(f"| {configuration} | {period * 1e3:g} ms | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def cell(r: dict) -> str:
    if "failure" in r:
        return "failed"
    figures = f"{r['backlash_error_peak_rad']:.3f} / {r['tracking_error_peak_rad']:.3f}"
    if r["held"]:
        return figures
    return f"**lost** ({'saturated, ' if r['saturated'] else ''}{figures})"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for configuration in args.configurations:
        case = next(c for c in CASES if c.environment == "free" and c.configuration == configuration)
        for period in args.periods:
            for delay in args.delays:
                print(f"canrig run backlash-sweep: {configuration}, T = {period * 1e3:g} ms, delay {delay}",
                      file=sys.stderr, flush=True)
                rows.append(point(args, case, period, delay, out))
    (out / "backlash_sweep.json").write_text(json.dumps(rows, indent=2) + "\n")
    table = markdown(rows, args.periods, args.delays)
    (out / "backlash_sweep.md").write_text(table)
    print("cells: backlash error peak / tracking error peak [rad] over the steady cycle, free motion\n")
    print(table, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
