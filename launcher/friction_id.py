"""canrig-friction-id: identify the XY table's friction through the bus, emulator and
controller as two processes; prints the controller's JSON. It imports neither side."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from canwire.bus import LEAN_INTERFACE
from launcher.step import bus_arguments, run_pair

RIG_DIR = Path(__file__).resolve().parent.parent / "rigs" / "xy_table"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="canrig run friction-id", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/friction_id", help="directory for the results, plot and logs")
    parser.add_argument("--emulator-config", default=str(RIG_DIR / "emulator.toml"))
    parser.add_argument("--controller-config", default=str(RIG_DIR / "controller.toml"))
    parser.add_argument("-i", "--interface", default=LEAN_INTERFACE)
    parser.add_argument("-c", "--channel", help="bus channel (default: a fresh one)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bus = bus_arguments(args.interface, args.channel)
    emulator_cmd = [sys.executable, "-m", "emulator", "--config", args.emulator_config, *bus]
    controller_cmd = [sys.executable, "-m", "controller.rigs.xy_table.friction_id_cli", "--config", args.controller_config,
                      *bus, "--results", str(out / "friction_id.json"), "--plot", str(out / "friction_id.png"), "--json"]
    done = run_pair(emulator_cmd, controller_cmd, out, "friction_id")
    print(done.stdout, end="")
    return done.returncode


if __name__ == "__main__":
    sys.exit(main())
