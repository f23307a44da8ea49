"""canrig-step: the fine-stage step scenario, emulator and controller as two OS processes.

For each virtual actuation point L_fx it starts the emulator daemon, runs the controller
daemon against it on a bus of their own (a fresh lean-bus channel unless told
otherwise), stops the emulator with SIGTERM, and prints one JSON object with the metrics.
It imports neither side: it only starts their console entry points.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from canwire.bus import LEAN_INTERFACE, fresh_bus_arguments

RIG_DIR = Path(__file__).resolve().parent.parent / "rigs" / "fine_stage"
PAPER_L_FX = (0.0, 0.033, 0.051)  # CoR-driven, between, CoG-driven (paper 000, section 5)
EMULATOR_STOP_TIMEOUT_S = 10.0
READY_TIMEOUT_S = 120.0  # a slow machine is slow to import numpy, scipy and cantools
EMULATOR_READY = "emulating"  # the emulator's log line once its bus is open


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canrig run step", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results", help="directory for results, plots and logs")
    parser.add_argument("--pacing", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument("--L-fx", dest="L_fx", type=float, nargs="+", default=list(PAPER_L_FX))
    parser.add_argument("--decoupling", choices=("thrust_distribution", "precompensator"))
    parser.add_argument("--period", type=float, help="control period in s")
    parser.add_argument("--command-delay", type=float, help="lockstep: emulator's command delay after SYNC, s")
    parser.add_argument("--emulator-config", default=str(RIG_DIR / "emulator.toml"))
    parser.add_argument("--controller-config", default=str(RIG_DIR / "controller.toml"))
    parser.add_argument("-i", "--interface", default=LEAN_INTERFACE)
    parser.add_argument("-c", "--channel", help="bus channel (default: a fresh one per run)")
    return parser


def bus_arguments(interface: str, channel: str | None) -> list[str]:
    """The bus flags of one run: a fresh channel (a multicast group and port for
    udp_multicast) unless a channel is given."""
    return ["--interface", interface, "--channel", channel] if channel else fresh_bus_arguments(interface)


def wait_until_ready(log_path: Path, emulator: subprocess.Popen) -> None:
    """The controller starts once the emulator listens, so that no SYNC goes unheard."""
    deadline = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < deadline and emulator.poll() is None:
        if EMULATOR_READY in log_path.read_text():
            return
        time.sleep(0.05)
    raise SystemExit(f"{Path(sys.argv[0]).name}: the emulator did not start (status {emulator.poll()}); see {log_path}")


def run_pair(emulator_cmd: list[str], controller_cmd: list[str], out: Path, tag: str) -> subprocess.CompletedProcess:
    """The emulator in the background, the controller once it listens, to its end (stdout
    captured), then the emulator stopped with SIGTERM; both logs in `out`."""
    with open(out / f"emulator_{tag}.log", "w") as emulator_log, open(out / f"controller_{tag}.log", "w") as controller_log:
        emulator = subprocess.Popen(emulator_cmd, stderr=emulator_log, env=_env())
        try:
            wait_until_ready(out / f"emulator_{tag}.log", emulator)
            return subprocess.run(controller_cmd, stdout=subprocess.PIPE, stderr=controller_log, text=True, env=_env())
        finally:
            emulator.send_signal(signal.SIGTERM)
            emulator.wait(timeout=EMULATOR_STOP_TIMEOUT_S)


def run_one(args: argparse.Namespace, L_fx: float, out: Path) -> dict:
    """One emulator + controller pair for one L_fx; returns the controller's results."""
    tag = f"L_fx_{L_fx:.3f}"
    bus = bus_arguments(args.interface, args.channel)
    common = ["--pacing", args.pacing] + (["--period", str(args.period)] if args.period else [])
    emulator_cmd = [sys.executable, "-m", "emulator", "--config", args.emulator_config, *bus, *common,
                    "--results", str(out / f"emulator_{tag}.json")]
    if args.command_delay is not None:
        emulator_cmd += ["--command-delay", str(args.command_delay)]
    controller_cmd = [sys.executable, "-m", "controller", "--config", args.controller_config, *bus, *common,
                      "--L-fx", str(L_fx), "--results", str(out / f"step_{tag}.json"),
                      "--plot", str(out / f"step_{tag}.png"), "--json"]
    if args.decoupling:
        controller_cmd += ["--decoupling", args.decoupling]
    controller = run_pair(emulator_cmd, controller_cmd, out, tag)
    if controller.returncode != 0 or not controller.stdout.strip():
        raise SystemExit(f"canrig-step: controller failed for L_fx = {L_fx} (status {controller.returncode}); see {out}/controller_{tag}.log")
    return json.loads(controller.stdout)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    project_root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = project_root + os.pathsep + env.get("PYTHONPATH", "")
    return env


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
    return 0


if __name__ == "__main__":
    sys.exit(main())
