"""canrig run dual-stage: paper 002's scenarios on the dual stage, two processes per case.

Each case is a fresh emulator + controller daemon pair on a bus of its own, its jobs requested
over the bus one after the other:
- fine steps at home, one per axis (x, y by 1 um, alpha by 0.001 deg), after the supervisor
  has brought the platform to done: overshoot and 2 % settling against the paper's
  2.66 / 4.69 / 6.12 % and 16 / 22 / 10 ms; with no command delay (the loop the design
  assumed), the emulator's one period (CANopen's synchronous PDOs) and one period more (what
  the bus does to the loop); and with the stacks' hysteresis on (emulator_hysteresis.toml);
- a 1 mm move in x: when the supervisor switched to fine and to done, what the coarse stage
  alone had reached, from when the error stayed within 0.1 um;
- the circle of section 4.3.2 at alpha = 0, 45 and -45 deg (the config's radius and the
  paper's 6 mm/min): the contour error against the paper's 0.3 um, the tilt error at the
  platform's edge against its 0.9 um;
- with --schedule, gain scheduling on and off over nine poses (x at -2, 0, 2 mm by alpha at
  -45, 0, 45 deg: the two pose factors of the paper's L9 array), a step per axis at each.
It prints the tables the README quotes and keeps every job's results and trace. It imports
neither side.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from canwire.bus import LEAN_INTERFACE
from canwire.daemon import positive
from launcher.host import Daemons, HostError, bus_arguments, output_directory

RIG_DIR = Path(__file__).resolve().parent.parent / "rigs" / "dual_stage"
JOB_TIMEOUT_S = 600.0
AXES = ("x", "y", "alpha")
PAPER_STEP = {"x": (2.66, 0.016), "y": (4.69, 0.022), "alpha": (6.12, 0.010)}  # overshoot %, settling s (Fig. 13)
CIRCLE_TILTS_DEG = (0.0, 45.0, -45.0)
PAPER_SN_GAIN_DB = (5.33, 1.31)  # Fig. 16: what scheduling gained in the S/N of overshoot and of settling
POSES = tuple((x, alpha) for x in (-2e-3, 0.0, 2e-3) for alpha in (-45.0, 0.0, 45.0))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canrig run dual-stage", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=output_directory, default="results/dual_stage", help="directory for the tables, results and logs")
    parser.add_argument("--period", type=positive, default=0.001, help="control period in s (default %(default)s)")
    parser.add_argument("--schedule", action="store_true", help="also gain scheduling on and off over nine poses")
    parser.add_argument("-i", "--interface", default=LEAN_INTERFACE, help="default: %(default)s")
    return parser


def run_case(args: argparse.Namespace, out: Path, tag: str, jobs: list[tuple[str, dict]],
             delay_periods: int = 1, emulator: str = "emulator.toml") -> list[dict]:
    """One daemon pair in lockstep, its jobs in turn: each job's results."""
    common = ["--pacing", "lockstep", "--period", repr(args.period)]
    emulator_args = ["--config", str(RIG_DIR / emulator), *common,
                     "--command-delay", repr(delay_periods * args.period)]
    daemons = Daemons(out, tag, emulator_args, RIG_DIR / "controller.toml", common, bus_arguments(args.interface))
    results = []
    with daemons as host:
        for job, parameters in jobs:
            status = host.run(job, JOB_TIMEOUT_S, **parameters)
            if status.state != "done":
                raise HostError(f"{tag}: {job} ended in {status.state} ({status.error}); see {out}/controller_{tag}.log")
            results.append(json.loads((daemons.job_folder(status.job_counter, job) / "results.json").read_text()))
            print(f"canrig run dual-stage: {tag}: {results[-1]['verdict']}", file=sys.stderr, flush=True)
    return results


def step_job(axis: str, pose_x: float = 0.0, pose_alpha_deg: float = 0.0, scheduling: str = "on") -> tuple[str, dict]:
    return "step", {"axis": axis, "amplitude": 0.0, "scheduling": scheduling, "pose_x": pose_x,
                    "pose_alpha": math.radians(pose_alpha_deg), "duration": 0.0}


def step_rows(results: list[dict], delay: str) -> list[dict]:
    return [{"axis": r["axis"], "delay": delay, "overshoot_percent": r["metrics"]["overshoot_percent"],
             "settling_s": r["metrics"]["settling_time_s"], "window_s": r["metrics"]["window_s"], "pose": r["pose"],
             "scheduling": r["design"]["scheduling"]}
            for r in results]


def _ms(value: float | None) -> str:
    return "never" if value is None else f"{value * 1e3:.0f} ms"


def steps_markdown(rows: list[dict]) -> str:
    lines = ["| axis | command delay | overshoot | 2 % settling | paper (Fig. 13) |", "| --- | --- | --- | --- | --- |"]
    for r in rows:
        paper = PAPER_STEP[r["axis"]]
        lines.append(f"| {r['axis']} | {r['delay']} | {r['overshoot_percent']:.2f} % | {_ms(r['settling_s'])} "
                     f"| {paper[0]:.2f} %, {paper[1] * 1e3:.0f} ms |")
    return "\n".join(lines) + "\n"


def move_markdown(result: dict) -> str:
    m = result["metrics"]
    at_switch = "n/a" if m["coarse_error_at_switch"] is None else f"{m['coarse_error_at_switch'] * 1e6:.2f} um"
    final = m["final_error"]
    return ("| move | fine from | done at | coarse stage alone at the switch | within 0.1 um from | final error x, y, alpha |\n"
            "| --- | --- | --- | --- | --- | --- |\n"
            f"| x 0 -> {result['target']['x'] * 1e3:g} mm | {_s(m['fine_at_s'])} | {_s(m['done_at_s'])} | {at_switch} "
            f"| {_s(m['within_fine_band_from_s'])} | {final['x'] * 1e9:.0f} nm, {final['y'] * 1e9:.0f} nm, "
            f"{math.degrees(final['alpha']) * 1e3:.2f} mdeg |\n")


def circles_markdown(results: list[dict]) -> str:
    lines = ["| circle | contour error max / rms | tilt error at the edge max / rms | paper |", "| --- | --- | --- | --- |"]
    for r in results:
        m = r["metrics"]
        c, e = m["contour_error_m"], m["tilt_error_at_edge_m"]
        lines.append(f"| R {r['radius_m'] * 1e3:g} mm, {r['feed_m_s'] * 6e4:g} mm/min, alpha {math.degrees(r['alpha_rad']):.0f} deg "
                     f"| {c['max_abs'] * 1e6:.3f} / {c['rms'] * 1e6:.3f} um | {e['max_abs'] * 1e6:.3f} / {e['rms'] * 1e6:.3f} um "
                     f"| within 0.3 um (x-y), 0.9 um (tilt) |")
    return "\n".join(lines) + "\n"


def _s(value: float | None) -> str:
    return "never" if value is None else f"{value:.3f} s"


def signal_to_noise_db(values: list[float]) -> float:
    """The paper's eq (14), smaller-the-better: -10 log10(mean y^2)."""
    return -10.0 * math.log10(sum(v * v for v in values) / len(values))


def schedule_summary(rows: list[dict]) -> dict:
    """Eq (14) over every pose and axis, scheduling on and off: overshoot in %, settling in s (a
    step that never settles counted at its window's length)."""
    summary = {}
    for on in (True, False):
        chosen = [r for r in rows if r["scheduling"] is on]
        summary["on" if on else "off"] = {
            "overshoot_sn_db": signal_to_noise_db([r["overshoot_percent"] for r in chosen]),
            "settling_sn_db": signal_to_noise_db([r["window_s"] if r["settling_s"] is None else r["settling_s"] for r in chosen]),
        }
    return summary


def schedule_markdown(rows: list[dict]) -> str:
    lines = ["| pose x, alpha | axis | overshoot, scheduling on / off | 2 % settling, on / off |", "| --- | --- | --- | --- |"]
    keyed = {(r["pose"]["x"], round(math.degrees(r["pose"]["alpha"])), r["axis"], r["scheduling"]): r for r in rows}
    for x, alpha in POSES:
        for axis in AXES:
            on, off = keyed[(x, round(alpha), axis, True)], keyed[(x, round(alpha), axis, False)]
            lines.append(f"| {x * 1e3:g} mm, {alpha:g} deg | {axis} | {on['overshoot_percent']:.2f} / "
                         f"{off['overshoot_percent']:.2f} % | {_ms(on['settling_s'])} / {_ms(off['settling_s'])} |")
    sn = schedule_summary(rows)
    lines.append(f"| eq (14) S/N over all, on / off | | {sn['on']['overshoot_sn_db']:.2f} / {sn['off']['overshoot_sn_db']:.2f} dB "
                 f"(paper: {PAPER_SN_GAIN_DB[0]} dB better on) | {sn['on']['settling_sn_db']:.2f} / "
                 f"{sn['off']['settling_sn_db']:.2f} dB (paper: {PAPER_SN_GAIN_DB[1]} dB better on) |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        steps = []
        for periods, label in ((0, "none (the design's own loop)"), (1, "1 period (synchronous PDOs)"), (2, "2 periods")):
            steps += step_rows(run_case(args, out, f"steps_delay{periods}", [step_job(a) for a in AXES], periods), label)
        steps += step_rows(run_case(args, out, "steps_hysteresis", [step_job(a) for a in AXES], 1, "emulator_hysteresis.toml"),
                           "1 period, the stacks' hysteresis on")
        (move,) = run_case(args, out, "move", [("move", {"x": 1e-3, "y": 0.0, "alpha": 0.0, "duration": 0.0})])
        circles = run_case(args, out, "circles", [("circle", {"alpha": math.radians(a), "radius": 0.0, "feed": 0.0, "duration": 0.0})
                                                  for a in CIRCLE_TILTS_DEG])
        schedule = []
        if args.schedule:
            jobs = [step_job(a, x, alpha, s) for x, alpha in POSES for a in AXES for s in ("on", "off")]
            schedule = step_rows(run_case(args, out, "schedule", jobs), "1 period")
    except HostError as exc:
        raise SystemExit(f"canrig run dual-stage: {exc}") from None
    text = (steps_markdown(steps) + "\n" + move_markdown(move) + "\n" + circles_markdown(circles)
            + ("\n" + schedule_markdown(schedule) if schedule else ""))
    tables = {"steps": steps, "move": move["metrics"], "circles": [c["metrics"] | {"alpha_rad": c["alpha_rad"]} for c in circles],
              "schedule": schedule, "schedule_sn_db": schedule_summary(schedule) if schedule else None}
    (out / "dual_stage_tables.json").write_text(json.dumps(tables, indent=2) + "\n")
    (out / "dual_stage_tables.md").write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
