"""canrig run identify: identify a rig's frequency response through the bus, as two processes.

Starts an emulator and a controller daemon (given the identification config) on a bus of their
own, requests the `identify` job over the bus, waits for its status, copies the job's data and
plots to --out, stops both daemons with SIGTERM, and ends with a one-line verdict: passed or
failed against the model, with the worst error. The rig is the one the identification config's
controller config names. Other options go to the daemon (--L-fx, --closed-loop, --periods, ...;
see `canrig controller --help`). It imports neither side.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from canwire.bus import LEAN_INTERFACE
from canwire.daemon import finite_non_negative
from launcher.host import HostError, add_pacing_options, bus_arguments, output_directory, pacing_arguments, run_one_job

RIG_DIR = Path(__file__).resolve().parent.parent / "rigs" / "fine_stage"
JOB_TIMEOUT_S = 3600.0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canrig run identify", description=__doc__.splitlines()[0],
                                     epilog="Other options go to the controller daemon (see canrig controller --help).")
    parser.add_argument("--out", type=output_directory, default="results/identify", help="directory for data, plots and logs (default: %(default)s)")
    add_pacing_options(parser)
    parser.add_argument("--command-delay", type=finite_non_negative, help="lockstep: emulator's command delay after SYNC, s")
    parser.add_argument("--emulator-config", default=str(RIG_DIR / "emulator.toml"))
    parser.add_argument("--config", default=str(RIG_DIR / "identify.toml"), help="identification config (default: %(default)s)")
    parser.add_argument("--check", action="store_true", help="exit 1 if the model comparison fails its tolerance")
    parser.add_argument("--json", action="store_true", help="print the job's report as one JSON object on stdout")
    parser.add_argument("-i", "--interface", default=LEAN_INTERFACE, help="default: %(default)s")
    parser.add_argument("-c", "--channel", help="bus channel (default: a fresh one per pair of daemons)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args, passthrough = build_parser().parse_known_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    common = pacing_arguments(args)
    emulator_args = ["--config", args.emulator_config, *common, "--results", str(out / "emulator.json")]
    if args.command_delay is not None:
        emulator_args += ["--command-delay", str(args.command_delay)]
    # The identification config extends the rig's controller config: the daemon runs on it.
    controller_args = [*common, "--identification", args.config, *passthrough]
    try:
        report, _status = run_one_job(out, "identify", emulator_args, args.config, controller_args,
                                      bus_arguments(args.interface, args.channel), "identify", JOB_TIMEOUT_S,
                                      points="configured", loop="config")
    except HostError as exc:
        print(f"canrig run identify: identification ended with {exc}", file=sys.stderr, flush=True)
        return 1
    folder = Path(report["folder"])
    for item in folder.iterdir():
        if item.is_file() and item.name != "results.json":
            shutil.copy2(item, out / item.name)
    if args.json:
        print(json.dumps(report, sort_keys=True), flush=True)
    print(f"canrig run identify: {report['verdict']}", file=sys.stderr, flush=True)
    if args.check and not report["passed"]:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
