"""canrig codec benchmark: what encoding and decoding one frame costs, against baselines of the same run.

Not a test: it asserts nothing and prints figures. For every message of the fine stage's DBC
(dbc/fine_stage.dbc), BusCodec.encode (counter and CRC filled in) and BusCodec.decode (every
check: ID, frame type, length, CRC, range, counter sequence) are timed per frame, in batches,
interleaved round by round with the baselines so that a noisy shared machine slows them alike:

- an empty call (the loop and call overhead every row includes),
- a bare can.Message built from bytes (what any sender pays for a frame; encode includes one).

Each row gives the min and the median over rounds of the mean per frame of one batch.

    python benchmarks/codec_benchmark.py [--rounds 200] [--batch 256] [--json]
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

import can  # noqa: E402

from canwire.codec import BusCodec, Rx, load_dbc  # noqa: E402
from benchmarks.output import emit  # noqa: E402

DBC_PATH = ROOT / "dbc" / "fine_stage.dbc"
COUNTER, CRC = "AliveCounter", "CRC"
# Frames the emulator sends as raw encoder counts (BusCodec.encode(raw=True)).
RAW_MESSAGES = {"XSENS_Position", "THSENS_Angle", "TRUTH_Xm", "TRUTH_ThetaY"}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="codec_benchmark", description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=200, help="batches per row (default 200)")
    parser.add_argument("--batch", type=int, default=256, help="frames per batch (default 256: one counter cycle)")
    parser.add_argument("--dbc", default=str(DBC_PATH), help="DBC file (default: the fine stage's)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    return parser


def typical_values(message, raw: bool) -> dict[str, float]:
    """A value for every signal a caller gives: 0.3 of the way up its DBC range, on its grid;
    for a multiplexed message, the signals of its multiplexer's first value."""
    selected = {sig.name: min(i for s in message.signals if s.multiplexer_signal == sig.name for i in s.multiplexer_ids)
                for sig in message.signals if sig.is_multiplexer}
    values: dict[str, float] = dict(selected)
    for sig in message.signals:
        if sig.name in (COUNTER, CRC) or sig.name in selected:
            continue
        if sig.multiplexer_signal is not None and selected[sig.multiplexer_signal] not in sig.multiplexer_ids:
            continue
        low = sig.minimum if sig.minimum is not None else 0.0
        high = sig.maximum if sig.maximum is not None else 0.0
        counts = round((low + 0.3 * (high - low) - sig.offset) / sig.scale)
        values[sig.name] = counts if raw else counts * sig.scale + sig.offset
    return values


def time_batch(fn, items) -> float:
    """Mean seconds per call of fn(item) over one pass of items."""
    start = time.perf_counter_ns()
    for item in items:
        fn(item)
    return (time.perf_counter_ns() - start) * 1e-9 / len(items)


def run(rounds: int, batch: int, dbc_path: str) -> dict:
    db = load_dbc(dbc_path)
    names = [m.name for m in db.messages]
    tx = BusCodec(db, rx=[], tx=names, counter_signal=COUNTER, crc_signal=CRC)
    rx = BusCodec(db, rx=names, tx=[], counter_signal=COUNTER, crc_signal=CRC)
    cases = {}
    for name in names:
        raw = name in RAW_MESSAGES
        values = typical_values(db.get_message_by_name(name), raw)
        frames = [tx.encode(name, values, raw=raw) for _ in range(batch)]  # one consecutive counter run
        for frame in frames:  # warm up and check: every frame must pass every check
            assert isinstance(rx.decode(frame, raw=raw), Rx), name
        cases[name] = (raw, values, frames)
    message = db.get_message_by_name(names[0])
    payload = bytes(message.length)
    items = [None] * batch

    def empty(_):
        return None

    def bare_frame(_):
        return can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=payload)

    rows: dict[str, list[float]] = {"empty call": [], "can.Message from bytes": []}
    for name in names:
        rows[f"encode {name}"] = []
        rows[f"decode {name}"] = []
    gc_was_enabled = gc.isenabled()
    gc.disable()  # the loop's own figures; collector pauses are a separate matter (canwire.gc_quiet)
    try:
        for _ in range(rounds):
            rows["empty call"].append(time_batch(empty, items))
            rows["can.Message from bytes"].append(time_batch(bare_frame, items))
            for name, (raw, values, frames) in cases.items():
                rows[f"encode {name}"].append(time_batch(lambda _, n=name, v=values, r=raw: tx.encode(n, v, raw=r), items))
                rows[f"decode {name}"].append(time_batch(lambda f, r=raw: rx.decode(f, raw=r), frames))
    finally:
        if gc_was_enabled:
            gc.enable()
    assert sum(rx.stats.errors.values()) == 0, rx.stats.errors
    summary = {
        label: {"min_us": min(samples) * 1e6, "p50_us": statistics.median(samples) * 1e6}
        for label, samples in rows.items()
    }
    encode_p50 = [summary[f"encode {n}"]["p50_us"] for n in names]
    decode_p50 = [summary[f"decode {n}"]["p50_us"] for n in names]
    summary["all messages"] = {
        "encode_p50_us_median": statistics.median(encode_p50),
        "encode_p50_us_max": max(encode_p50),
        "decode_p50_us_median": statistics.median(decode_p50),
        "decode_p50_us_max": max(decode_p50),
    }
    return {"dbc": dbc_path, "rounds": rounds, "batch": batch, "raw_messages": sorted(RAW_MESSAGES), "rows": summary}


def print_table(result: dict) -> None:
    print(f"codec per frame, {result['rounds']} rounds x {result['batch']} frames, {Path(result['dbc']).name}")
    print(f"{'':34s} {'min us':>8s} {'p50 us':>8s}")
    for label, row in result["rows"].items():
        if "min_us" in row:
            mark = " (raw counts)" if label.split(" ", 1)[-1] in RAW_MESSAGES else ""
            print(f"{label:34s} {row['min_us']:8.2f} {row['p50_us']:8.2f}{mark}")
    total = result["rows"]["all messages"]
    print(
        f"over all messages, p50: encode median {total['encode_p50_us_median']:.2f} us, max {total['encode_p50_us_max']:.2f} us;"
        f" decode median {total['decode_p50_us_median']:.2f} us, max {total['decode_p50_us_max']:.2f} us"
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return emit(run(args.rounds, args.batch, args.dbc), args.json, print_table)


if __name__ == "__main__":
    sys.exit(main())
