"""canrig-identify: identify the emulated rig through the bus, emulator and controller as two processes.

Starts the emulator daemon on a bus of its own (a fresh lean-bus channel unless
told otherwise), runs canrig-identify-controller against it (every option after the
launcher's own goes to it), stops the emulator with SIGTERM, and exits with the
controller's status. It imports neither side.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from canwire.bus import LEAN_INTERFACE
from launcher.step import EMULATOR_STOP_TIMEOUT_S, RIG_DIR, _env, bus_arguments, wait_until_ready


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canrig run identify", description=__doc__.splitlines()[0],
                                     epilog="Other options go to canrig-identify-controller (see its --help).")
    parser.add_argument("--out", default="results/identify", help="directory for data, plots and logs")
    parser.add_argument("--pacing", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument("--period", type=float, help="control period in s (both daemons)")
    parser.add_argument("--command-delay", type=float, help="lockstep: emulator's command delay after SYNC, s")
    parser.add_argument("--emulator-config", default=str(RIG_DIR / "emulator.toml"))
    parser.add_argument("--config", default=str(RIG_DIR / "identify.toml"), help="identification config")
    parser.add_argument("-i", "--interface", default=LEAN_INTERFACE)
    parser.add_argument("-c", "--channel", help="bus channel (default: a fresh one)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args, passthrough = build_parser().parse_known_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bus = bus_arguments(args.interface, args.channel)
    common = ["--pacing", args.pacing] + (["--period", str(args.period)] if args.period else [])
    emulator_cmd = [sys.executable, "-m", "emulator", "--config", args.emulator_config, *bus, *common,
                    "--results", str(out / "emulator.json")]
    if args.command_delay is not None:
        emulator_cmd += ["--command-delay", str(args.command_delay)]
    controller_cmd = [sys.executable, "-m", "controller.identify_cli", "--config", args.config, *bus, *common,
                      "--out", str(out), *passthrough]
    with open(out / "emulator.log", "w") as emulator_log:
        emulator = subprocess.Popen(emulator_cmd, stderr=emulator_log, env=_env())
        try:
            wait_until_ready(out / "emulator.log", emulator)
            controller = subprocess.run(controller_cmd, env=_env())
        finally:
            emulator.terminate()
            emulator.wait(timeout=EMULATOR_STOP_TIMEOUT_S)
    return controller.returncode


if __name__ == "__main__":
    sys.exit(main())
