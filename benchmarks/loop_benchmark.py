"""canrig loop benchmark: how well the 1 kHz loop keeps time here, against baselines of the same run.

Not a test: it asserts nothing and prints figures. Both daemons run as two OS processes on a
fresh udp_multicast group and port per run, first with realtime pacing, then with lockstep pacing. The
baselines, measured in the same run so the figures can be read on a noisy shared machine:
a time.sleep absolute-deadline loop with no bus (the floor of realtime pacing here), and a bare
python-can udp_multicast ping-pong between two processes (no codec, no physics).

    python benchmarks/loop_benchmark.py [--period 0.001] [--realtime-seconds 10] [--json] [--output FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout without an install, too

import can  # noqa: E402

from canwire.bus import fresh_udp_bus  # noqa: E402
from controller.evaluation.metrics import distribution  # noqa: E402
from launcher.host import env as child_env  # noqa: E402

RIG_DIR = ROOT / "rigs" / "fine_stage"
EMULATOR_CONFIG, CONTROLLER_CONFIG = RIG_DIR / "emulator.toml", RIG_DIR / "controller.toml"
# Realtime timing runs tolerate stale feedback, so a loop that cannot keep up is still measured.
TIMING_CONFIGS = {
    "realtime": (ROOT / "benchmarks" / "timing_emulator.toml", ROOT / "benchmarks" / "timing_controller.toml"),
    "lockstep": (EMULATOR_CONFIG, CONTROLLER_CONFIG),
}
PING_ID, PONG_ID = 0x7A0, 0x7A1
STOP_TIMEOUT_S = 10.0  # SIGTERM, then kill after this long
PING_TIMEOUT_S = 1.0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canrig benchmark", description=__doc__.splitlines()[0])
    parser.add_argument("--period", type=float, default=0.001, help="control period in s (default 0.001)")
    parser.add_argument("--realtime-seconds", type=float, default=10.0, help="realtime scenario length, s (default 10)")
    parser.add_argument("--lockstep-seconds", type=float, default=3.0, help="lockstep scenario length, simulated s (default 3)")
    parser.add_argument("--floor-seconds", type=float, default=3.0, help="length of the sleep-only loop, s (default 3)")
    parser.add_argument("--pings", type=int, default=3000, help="ping-pong round trips (default 3000)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--output", help="also write the JSON here")
    parser.add_argument("--echo", metavar="GROUP:PORT", help=argparse.SUPPRESS)  # the ping-pong's far side
    return parser


def stop(proc: subprocess.Popen) -> None:
    """SIGTERM (the daemons then write their results), and kill if it is still there after a while."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextmanager
def child(cmd: list[str], **popen_kwargs) -> Iterator[subprocess.Popen]:
    """A child process that is stopped on leaving, whatever the reason (error, Ctrl-C, SIGTERM)."""
    proc = subprocess.Popen(cmd, env=child_env(), **popen_kwargs)
    try:
        yield proc
    finally:
        stop(proc)


def tail(path: Path, lines: int = 5) -> str:
    return "\n".join(path.read_text(errors="replace").splitlines()[-lines:]) if path.exists() else ""


def sleep_floor(period: float, seconds: float) -> dict | None:
    """Lateness of a bare time.sleep loop on absolute deadlines, as the controller paces itself."""
    lateness = []
    t0 = time.monotonic()
    for k in range(1, round(seconds / period) + 1):
        deadline = t0 + k * period
        remaining = deadline - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
        lateness.append(time.monotonic() - deadline)
    return distribution(lateness)


def open_udp(where: str) -> can.BusABC:
    group, port = where.rsplit(":", 1)
    return can.Bus(interface="udp_multicast", channel=group, port=int(port))


def echo(where: str) -> int:
    """The ping-pong's far side (on GROUP:PORT): answer every ping with a pong of the same data."""
    bus = open_udp(where)
    try:
        while True:
            msg = bus.recv(timeout=0.1)
            if msg is not None and msg.arbitration_id == PING_ID:
                bus.send(can.Message(arbitration_id=PONG_ID, data=msg.data, is_extended_id=False))
    except KeyboardInterrupt:
        return 0
    finally:
        bus.shutdown()


def ping(bus: can.BusABC, data: bytes) -> float | None:
    """Round trip of one ping to its pong, or None; our own pings come back too and are skipped."""
    start = time.perf_counter()
    bus.send(can.Message(arbitration_id=PING_ID, data=data, is_extended_id=False))
    while (left := start + PING_TIMEOUT_S - time.perf_counter()) > 0:
        msg = bus.recv(timeout=left)
        if msg is not None and msg.arbitration_id == PONG_ID and bytes(msg.data) == data:
            return time.perf_counter() - start
    return None


def ping_pong(count: int, warmup: int = 100) -> dict:
    """Round trip of one frame to a second process and back, bare python-can, no codec."""
    where = "%s:%d" % fresh_udp_bus()
    with child([sys.executable, str(Path(__file__).resolve()), "--echo", where]):
        bus = open_udp(where)
        try:
            if not any(ping(bus, b"\xff\xff") is not None for _ in range(30)):  # wait for the echo to be up
                raise RuntimeError("ping-pong: the echo process never answered")
            rtts = [ping(bus, bytes([i & 0xFF, (i >> 8) & 0x7F])) for i in range(warmup + count)][warmup:]
        finally:
            bus.shutdown()
    answered = [r for r in rtts if r is not None]
    return {"round_trip_s": distribution(answered), "lost": len(rtts) - len(answered)}


def run_pair(pacing: str, period: float, duration: float, workdir: Path) -> tuple[dict, dict]:
    """Emulator and controller on a fresh bus; the controller's and the emulator's results."""
    group, port = fresh_udp_bus()
    common = ["--interface", "udp_multicast", "--channel", group, "--port", str(port), "--pacing", pacing,
              "--period", str(period), "--log-level", "WARNING"]
    emulator_json, emulator_log, controller_log = (workdir / f"{name}_{pacing}.{ext}" for name, ext in
                                                   (("emulator", "json"), ("emulator", "log"), ("controller", "log")))
    emulator_config, controller_config = TIMING_CONFIGS[pacing]
    emulator_cmd = [sys.executable, "-m", "emulator", "--config", str(emulator_config), *common, "--results", str(emulator_json)]
    controller_cmd = [sys.executable, "-m", "controller", "--config", str(controller_config), *common,
                      "--duration", str(duration), "--json"]
    with open(emulator_log, "w") as elog, open(controller_log, "w") as clog:
        with child(emulator_cmd, stderr=elog) as emulator:
            with child(controller_cmd, stdout=subprocess.PIPE, stderr=clog, text=True) as controller:
                stdout, _ = controller.communicate(timeout=60 + 30 * duration)
    if not stdout.strip():
        raise RuntimeError(f"{pacing}: controller gave no results (status {controller.returncode}):\n{tail(controller_log)}")
    if not emulator_json.exists():
        raise RuntimeError(f"{pacing}: emulator wrote no results (status {emulator.returncode}):\n{tail(emulator_log)}")
    return json.loads(stdout), json.loads(emulator_json.read_text())


def realtime_figures(results: dict, emulator: dict) -> dict:
    cycle = results["cycle_time"]
    percent = 100.0 / (cycle["cycles"] or 1)
    return {"outcome": results["outcome"], "reason": results["reason"], "cycles": cycle["cycles"],
            "sync_lateness_s": cycle["sync_lateness_s"],
            "busy_s": cycle["busy_s"], "deadline_misses": cycle["deadline_misses"],
            "deadline_miss_percent": cycle["deadline_misses"] * percent,
            "incomplete_feedback_cycles": cycle["incomplete_feedback_cycles"],
            "incomplete_feedback_percent": cycle["incomplete_feedback_cycles"] * percent,
            "command_delay_after_sync_s": emulator.get("command_delay_after_sync_s")}


def lockstep_figures(results: dict, round_trip: dict | None) -> dict:
    cycle, busy = results["cycle_time"], results["cycle_time"]["busy_s"]
    return {"outcome": results["outcome"], "reason": results["reason"], "cycles": cycle["cycles"],
            "real_time_factor": cycle["real_time_factor"],
            "wall_per_cycle_s": busy,  # busy = SYNC sent to commands sent; lockstep starts the next cycle at once
            "cycle_over_round_trip_p50": busy["p50"] / round_trip["p50"] if busy and round_trip else None}


def command_delay_check(measured: dict | None, period: float) -> dict:
    """The measured SYNC-to-command delay p50, rounded to the internal step, against emulator.toml."""
    timing = tomllib.loads(EMULATOR_CONFIG.read_text())["timing"]
    step, configured = period / timing["substeps_per_period"], timing["lockstep_command_delay_s"]
    suggested = round(measured["p50"] / step) * step if measured else None
    return {"configured_s": configured, "measured_p50_s": measured["p50"] if measured else None, "internal_step_s": step,
            "suggested_s": suggested, "matches": None if suggested is None else abs(suggested - configured) < step / 2}


def us(seconds: float | None) -> str:
    return "n/a" if seconds is None else f"{seconds * 1e6:.1f}"


def dist_line(label: str, d: dict | None) -> str:
    d = d or {}
    return f"  {label:<36}" + "".join(f" {k} {us(d.get(k)):>8}" for k in ("p50", "p99", "max")) + "  us"


def fmt(value: float | None, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def outcome(run: dict) -> str:
    return f"outcome {run['outcome']}" + (f" ({run['reason']})" if run["outcome"] != "completed" and run["reason"] else "")


def table(report: dict) -> str:
    base, rt, ls, check, m = (report[k] for k in ("baseline", "realtime", "lockstep", "command_delay_check", "machine"))
    lost = base["ping_pong"]["lost"]
    verdict = {True: "matches", False: "DIFFERS", None: "n/a"}[check["matches"]]
    return "\n".join([
        f"canrig loop benchmark: period {report['period_s'] * 1e3:g} ms, {m['cpus']} CPUs,"
        f" load {m['load_average']}, Python {m['python']}",
        "baseline (no codec, no physics)",
        dist_line("sleep-only loop lateness", base["sleep_loop_lateness_s"]),
        dist_line("udp_multicast ping-pong round trip", base["ping_pong"]["round_trip_s"]) + (f"  ({lost} lost)" if lost else ""),
        f"realtime: {rt['cycles']} cycles, {outcome(rt)}",
        dist_line("SYNC lateness", rt["sync_lateness_s"]),
        dist_line("cycle busy time", rt["busy_s"]),
        f"  {'deadline misses':<36} {rt['deadline_misses']} ({rt['deadline_miss_percent']:.2f} % of cycles)",
        f"  {'incomplete feedback':<36} {rt['incomplete_feedback_cycles']} ({rt['incomplete_feedback_percent']:.2f} % of cycles)",
        dist_line("SYNC-to-command delay (emulator)", rt["command_delay_after_sync_s"]),
        f"  lockstep command delay: measured p50 {us(check['measured_p50_s'])} us, {us(check['suggested_s'])} us at the"
        f" {us(check['internal_step_s'])} us internal step; emulator.toml says {us(check['configured_s'])} us ({verdict})",
        f"lockstep: {ls['cycles']} cycles, {outcome(ls)}",
        f"  {'real-time factor':<36} {fmt(ls['real_time_factor'], '.3f')} simulated s per wall s",
        dist_line("wall time per cycle", ls["wall_per_cycle_s"]),
        f"  {'lockstep cycle / ping-pong (p50)':<36} {fmt(ls['cycle_over_round_trip_p50'], '.2f')}",
    ])


def benchmark(args: argparse.Namespace) -> dict:
    if args.realtime_seconds < 10:
        print("loop_benchmark: note: realtime scenario under 10 s; p99 and max are less telling", file=sys.stderr)
    floor = sleep_floor(args.period, args.floor_seconds)
    pings = ping_pong(args.pings)
    with tempfile.TemporaryDirectory(prefix="canrig-bench-") as tmp:
        rt_results, rt_emulator = run_pair("realtime", args.period, args.realtime_seconds, Path(tmp))
        ls_results, _ = run_pair("lockstep", args.period, args.lockstep_seconds, Path(tmp))
    realtime = realtime_figures(rt_results, rt_emulator)
    return {
        "period_s": args.period,
        "machine": {"cpus": os.cpu_count(), "load_average": [round(x, 2) for x in os.getloadavg()],
                    "python": sys.version.split()[0]},
        "baseline": {"sleep_loop_lateness_s": floor, "ping_pong": pings},
        "realtime": realtime,
        "lockstep": lockstep_figures(ls_results, pings["round_trip_s"]),
        "command_delay_check": command_delay_check(realtime["command_delay_after_sync_s"], args.period),
    }


def _exit_on_sigterm(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)  # unwinds through the finally blocks that stop the children


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.echo:
        return echo(args.echo)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        report = benchmark(args)
    except KeyboardInterrupt:
        return 130
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f"loop_benchmark: error: {exc}", file=sys.stderr)
        return 1
    text = json.dumps(report, indent=2)
    if args.output:
        Path(args.output).write_text(text + "\n")
    print(text if args.json else table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
