"""canrig-emulator: the emulated rig as a daemon on a CAN bus."""

from __future__ import annotations

import argparse
import logging
import sys

from canwire.daemon import (
    EXIT_OK, EXIT_RUN_FAILED, StopFlag, add_bus_arguments, finite_non_negative, load_then_open_bus, non_negative, positive, setup_logging, write_json,
)
from emulator.config import EmulatorConfig, load_emulator_config
from emulator.faults import Fault, load_faults
from emulator.service import EmulatorService, Pacing

PROGRAM = "canrig emulator"
log = logging.getLogger("canrig.emulator")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROGRAM, description=__doc__)
    parser.add_argument("--config", required=True, help="emulator rig config (TOML), e.g. rigs/fine_stage/emulator.toml")
    parser.add_argument("--pacing", choices=[p.value for p in Pacing], default="lockstep")
    parser.add_argument("--period", type=positive, help="control period in s (overrides the config)")
    parser.add_argument("--command-delay", type=finite_non_negative,
                        help="lockstep: apply each command this long after its SYNC, s, instead of when the "
                             "modelled bus ([bus]) has carried it (for delay experiments)")
    parser.add_argument("--busy-poll-us", type=non_negative, default=0.0,
                        help="poll the bus without sleeping where a frame is due: realtime, this many us before "
                             "each expected SYNC; lockstep, this long after each frame; saves the wake-up of an "
                             "idle CPU at the price of that CPU time (default: 0, off)")
    parser.add_argument("--wire-timing", action="store_true",
                        help="realtime: send each answer when the rig's modelled bus ([bus]) would have carried it, "
                             "so candump shows the wire's gaps and the controller meets them; costs a busy-wait "
                             "of the answers' wire time per SYNC (default: off, the burst goes at once)")
    parser.add_argument("--faults", help="play this fault schedule (TOML, README \"Fault injection\"), by rig time")
    parser.add_argument("--results", help="write frame counts and timing statistics here (JSON) at exit")
    add_bus_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.wire_timing and args.pacing != Pacing.REALTIME.value:
        parser.error("--wire-timing holds answers to the wall clock: realtime only (--pacing realtime)")
    setup_logging(args.log_level, PROGRAM)
    stop = StopFlag()
    started = load_then_open_bus(PROGRAM, args, lambda: _load(args))
    if isinstance(started, int):
        return started
    (config, faults), bus, where = started
    try:
        service = EmulatorService(config, bus, Pacing(args.pacing), command_delay_s=args.command_delay,
                                  busy_poll_s=args.busy_poll_us * 1e-6, wire_timing=args.wire_timing, faults=faults)
        log.info("emulating %s on %s, %s pacing", config.path.name, where, args.pacing)
        stop.notifier.ready(f"emulating {config.path.parent.name} on {where}, {args.pacing}")
        service.run(stop)
        stop.notifier.stopping()
        log.info("stopping on %s after %d SYNCs", stop.signal_name or "request", service.sync_count)
        report = service.report()
        log.info("frames: %s", report["frames"])
        if args.results:
            write_json(args.results, report)
        if service.bus_faults:  # the run saw a second producer: its results cannot be trusted
            log.error("%d bus fault(s) during the run; the first: %s", service.bus_fault_count, service.bus_faults[0])
    finally:
        bus.shutdown()
        logging.shutdown()
    return EXIT_RUN_FAILED if service.run_failed else EXIT_OK


def _load(args: argparse.Namespace) -> tuple[EmulatorConfig, list[Fault]]:
    config = load_emulator_config(args.config, period_s=args.period)
    return config, load_faults(args.faults, config) if args.faults else []


if __name__ == "__main__":
    sys.exit(main())
