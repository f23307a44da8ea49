"""canrig run friction-id: identify the XY table's friction through the bus: an emulator and a
controller daemon as two processes, the `friction_id` job requested over the bus; prints the
job's JSON and a one-line verdict with the identified levels. It imports neither side."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from canwire.bus import LEAN_INTERFACE
from launcher.host import HostError, bus_arguments, output_directory, run_one_job

RIG_DIR = Path(__file__).resolve().parent.parent / "rigs" / "xy_table"
JOB_TIMEOUT_S = 600.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="canrig run friction-id", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=output_directory, default="results/friction_id", help="directory for the results, plot and logs (default: %(default)s)")
    parser.add_argument("--pacing", choices=("lockstep", "realtime"), default="lockstep", help="default: %(default)s")
    parser.add_argument("--emulator-config", default=str(RIG_DIR / "emulator.toml"))
    parser.add_argument("--controller-config", default=str(RIG_DIR / "controller.toml"))
    parser.add_argument("-i", "--interface", default=LEAN_INTERFACE, help="default: %(default)s")
    parser.add_argument("-c", "--channel", help="bus channel (default: a fresh one per pair of daemons)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    common = ["--pacing", args.pacing]
    try:
        results, _status = run_one_job(out, "friction_id", ["--config", args.emulator_config, *common], args.controller_config,
                                       common, bus_arguments(args.interface, args.channel), "friction_id", JOB_TIMEOUT_S)
    except HostError as exc:
        print(f"canrig run friction-id: {exc}", file=sys.stderr)
        return 1
    (out / "friction_id.json").write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    plot = Path(results["folder"]) / "plot.png"
    if plot.exists():
        (out / "friction_id.png").write_bytes(plot.read_bytes())
    print(json.dumps(results, sort_keys=True))
    print(f"canrig run friction-id: {results['verdict']}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
