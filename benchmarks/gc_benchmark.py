"""canrig collector benchmark: garbage-collector pauses in an emulator-like loop, with and without quiet_gc.

Not a test: it asserts nothing and prints figures. With the emulator's and the controller's
modules loaded (numpy, scipy, cantools, python-can), it times a full collection before and
after a freeze, then runs the fine stage's per-period work (commands decoded, the rig advanced
one period and sampled, its answers encoded) for many periods twice: with the collector as
Python leaves it, and inside canwire.gc_quiet.quiet_gc(). gc.callbacks records every
collection that starts inside the loop: how many, of which generation, and how long it paused.

    python benchmarks/gc_benchmark.py [--periods 20000] [--json]
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))  # run from a checkout without an install, too (an install wins)

import controller.loop  # noqa: E402,F401  (what a controller process has loaded)
import emulator.service  # noqa: E402,F401  (what an emulator process has loaded)
from canwire.codec import BusCodec  # noqa: E402
from canwire.gc_quiet import quiet_gc  # noqa: E402
from benchmarks.output import emit  # noqa: E402
from benchmarks.physics_benchmark import LockstepDriver  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gc_benchmark", description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=20000, help="loop periods per run (default 20000)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    return parser


def full_collection_s(repeats: int = 5) -> tuple[float, float]:
    """(min, median) seconds of gc.collect() now."""
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        gc.collect()
        samples.append(time.perf_counter() - start)
    return min(samples), statistics.median(samples)


class Recorder:
    """Every collection that starts while recording: its generation and its pause."""

    def __init__(self) -> None:
        self.pauses: list[tuple[int, float]] = []
        self._started = 0.0
        self.recording = False

    def __call__(self, phase: str, info: dict) -> None:
        if not self.recording:
            return
        if phase == "start":
            self._started = time.perf_counter()
        else:
            self.pauses.append((info["generation"], time.perf_counter() - self._started))


def emulator_loop(periods: int) -> None:
    """The fine stage emulator's work per period, without a bus: decode, advance, sample, encode."""
    driver = LockstepDriver("fine_stage")
    config = driver.config
    sender = BusCodec(config.db, rx=[], tx=config.rx_messages(), counter_signal=config.counter_signal, crc_signal=config.crc_signal)
    node = BusCodec(config.db, rx=config.rx_messages(), tx=config.tx_messages(), counter_signal=config.counter_signal, crc_signal=config.crc_signal)
    commands = [(d.command_message, {d.controlword_signal: 0x0F, d.setpoint_signal: 0.1}) for d in config.drives]
    answers = [(d.feedback_message, {d.statusword_signal: 0x637, d.actual_signal: 0.5}) for d in config.drives]
    for _ in range(periods):
        node.decode(sender.encode(config.sync_message, {}))
        for message, signals in commands:
            node.decode(sender.encode(message, signals))
        driver.period_step()
        for message, signals in answers:
            node.encode(message, signals)


def run(periods: int) -> dict:
    recorder = Recorder()
    gc.callbacks.append(recorder)
    result: dict = {"periods": periods}
    try:
        gc.enable()
        gc.collect()
        result["tracked_objects"] = len(gc.get_objects())
        result["full_collection_ms"] = [v * 1e3 for v in full_collection_s()]
        for label in ("collector as Python leaves it", "inside quiet_gc()"):
            recorder.pauses = []
            if label == "inside quiet_gc()":
                with quiet_gc():
                    result["full_collection_after_freeze_ms"] = [v * 1e3 for v in full_collection_s()]
                    recorder.recording = True
                    start = time.perf_counter()
                    emulator_loop(periods)
                    wall = time.perf_counter() - start
                    recorder.recording = False
            else:
                recorder.recording = True
                start = time.perf_counter()
                emulator_loop(periods)
                wall = time.perf_counter() - start
                recorder.recording = False
            by_generation = {g: sum(1 for gen, _ in recorder.pauses if gen == g) for g in (0, 1, 2)}
            pauses = [p for _, p in recorder.pauses]
            result[label] = {
                "collections_by_generation": by_generation,
                "longest_pause_ms": max(pauses, default=0.0) * 1e3,
                "total_pause_ms": sum(pauses) * 1e3,
                "loop_wall_s": wall,
            }
    finally:
        gc.callbacks.remove(recorder)
        gc.enable()
    return result


def print_table(result: dict) -> None:
    lo, med = result["full_collection_ms"]
    flo, fmed = result["full_collection_after_freeze_ms"]
    print(f"tracked objects with emulator and controller loaded: {result['tracked_objects']}")
    print(f"full collection: min {lo:.2f} ms, p50 {med:.2f} ms; after freeze: min {flo:.3f} ms, p50 {fmed:.3f} ms")
    print(f"{result['periods']} fine-stage emulator periods (decode 4, advance + sample, encode 3):")
    for label in ("collector as Python leaves it", "inside quiet_gc()"):
        row = result[label]
        gens = row["collections_by_generation"]
        print(f"  {label:32s} collections gen0/1/2 {gens[0]}/{gens[1]}/{gens[2]}, longest pause "
              f"{row['longest_pause_ms']:.3f} ms, total {row['total_pause_ms']:.2f} ms, loop {row['loop_wall_s']:.2f} s")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return emit(run(args.periods), args.json, print_table)


if __name__ == "__main__":
    sys.exit(main())
