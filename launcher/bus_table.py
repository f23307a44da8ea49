"""canrig bus: each rig's cyclic frame set on classic CAN and on CAN FD, worst-case stuffing.

For every rig (its emulator config, or the ones given) and every bus of a list: the load at the
rig's loop rate, the span of one cycle (SYNC, every answer, the controller's compute time, every
command), and the fastest loop rate at which the frame set fits (emulator/bus_model.py's budget,
the one an emulator checks at start). On a classic bus every message travels as a classic frame,
on an FD bus every command and answer as an FD frame with bit-rate switch (SYNC and heartbeats
stay classic), whatever the rig's DBC says: the DBC's classic and FD twins (scripts/fd-dbc;
every rig's messages carry at most 8 bytes); a frame set with longer frames (one frame per node,
scripts/per-node-dbc) is FD only. A Markdown table: the README's "The bus's timing
model" quotes it.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from canwire.bustiming import BusSpec
from emulator.bus_model import cycle_budget
from emulator.config import load_emulator_config

ROOT = Path(__file__).resolve().parent.parent
RIG_CONFIGS = ("fine_stage", "xy_table", "backlash_pair", "dual_stage")
CLASSIC_MAX_BYTES = 8
BUSES = (BusSpec(250_000), BusSpec(500_000), BusSpec(1_000_000), BusSpec(1_000_000, 2_000_000),
         BusSpec(1_000_000, 5_000_000), BusSpec(1_000_000, 8_000_000))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="canrig bus", description=__doc__.splitlines()[0])
    parser.add_argument("--config", action="append", help="an emulator config (default: each rig's emulator.toml)")
    args = parser.parse_args(argv)
    paths = args.config or [str(ROOT / "rigs" / rig / "emulator.toml") for rig in RIG_CONFIGS]
    print("| rig | bus | load at its rate | one cycle | fits up to | its declared bus |")
    print("|---|---|---|---|---|---|")
    for path in paths:
        config = load_emulator_config(path)
        rate_hz = 1 / config.period_s
        longest = max(f.length for f in config.cycle_frames())
        for bus in BUSES:
            if not bus.fd and longest > CLASSIC_MAX_BYTES:  # one frame per node: an FD frame set
                print(f"| {config.rig} at {rate_hz:g} Hz | {bus.describe()} | - | - | none: its {longest}-byte frames "
                      "need CAN FD | |")
                continue
            frames = [dataclasses.replace(f, fd=bus.fd and f.pdo, bitrate_switch=bus.fd and f.pdo)
                      for f in config.cycle_frames()]
            budget = cycle_budget(bus, config.period_s, config.controller_compute_s, frames)
            declared = "yes" if bus == dataclasses.replace(config.bus, exact_stuffing=True) else ""
            print(f"| {config.rig} at {rate_hz:g} Hz | {bus.describe()} | {100 * budget.load:.1f} % "
                  f"| {budget.busiest_cycle_s * 1e6:.0f} us | {1 / budget.fastest_period_s():.0f} Hz"
                  f"{'' if budget.fits else ' (not its rate)'} | {declared} |")
    return 0
