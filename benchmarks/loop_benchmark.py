"""canrig loop benchmark: the 1 kHz fine-stage loop against the floor of the same frames, per transport.

Not a test: it asserts nothing and prints figures. Per transport (canrig's default where vcan0
is absent, and python-can's udp_multicast), in one run so the figures can be read on a noisy
shared machine:
- the floor: the fine stage's frame pattern between two processes with no codec and no physics
  (benchmarks/floor_loop.py), paced and timed as controller/loop.py paces and times its cycle;
- realtime: both daemons as OS processes, the step scenario for the same length, with the
  critical path's links from both daemons' reports (SYNC to first answer, the burst, the
  controller's last answer to commands; the emulator's SYNC to its first answer sent);
- lockstep: the same run as fast as the two processes go, its real-time factor;
- both canrig runs again with both daemons' --busy-poll-us (default 400 us; 0 skips them);
- the realtime run once more with the emulator's --wire-timing (each answer held to its modelled
  end on the rig's bus: what that costs the loop; --no-wire-timing skips it).
Every realtime run also gives the emulator's realtime bus model: the load per cycle, the frames
the machine's bus would have lost, the commands' latency on its wire.
Each run gives the CPU it used, per process, as a fraction of one core (busy-polling buys its
latency with that CPU), and the share of the machine's CPU the hypervisor stole meanwhile (on a
VM a stolen vCPU stalls a loop for milliseconds: the tails are then the host's, not ours). The issue's targets (issue 11) are printed beside the figures as met or not.

    canrig benchmark [--period 0.001] [--realtime-seconds 60] [--interface udp_multicast ...] [--json]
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
from pathlib import Path
from typing import Callable

from benchmarks.floor_loop import bus_config_for, floor_loop, process_cpu_s
from canwire.bus import resolve_bus_config
from canwire.daemon import positive
from canwire.stats import distribution
from launcher.host import Daemons, HostError

ROOT = Path(__file__).resolve().parent.parent
RIG_DIR = ROOT / "rigs" / "fine_stage"
EMULATOR_CONFIG, CONTROLLER_CONFIG = RIG_DIR / "emulator.toml", RIG_DIR / "controller.toml"
# Realtime timing runs tolerate stale feedback, so a loop that cannot keep up is still measured.
TIMING_CONFIGS = {
    "realtime": (ROOT / "benchmarks" / "timing_emulator.toml", ROOT / "benchmarks" / "timing_controller.toml"),
    "lockstep": (EMULATOR_CONFIG, CONTROLLER_CONFIG),
}
TRANSPORTS = (None, "udp_multicast")  # None: canrig's default (canwire/bus.py)
# Issue 11's figures for this machine, quiet, 60 s (the floor's ratios, and absolute bounds).
TARGETS = {"miss_over_floor": 2.0, "miss_percent": 1.0, "lateness_p99_over_floor": 1.5,
           "busy_p50_s": 300e-6, "busy_p99_s": 600e-6, "lockstep_real_time_factor": 5.0}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canrig benchmark", description=__doc__.splitlines()[0])
    parser.add_argument("--period", type=positive, default=0.001, help="control period in s (default %(default)s)")
    parser.add_argument("--realtime-seconds", type=positive, default=60.0,
                        help="realtime run and floor loop length, s (default %(default)s)")
    parser.add_argument("--lockstep-seconds", type=float, default=5.0, help="lockstep run, simulated s (default %(default)s)")
    parser.add_argument("--sleep-seconds", type=float, default=3.0, help="sleep-only loop, s (default %(default)s)")
    parser.add_argument("--busy-poll-us", type=float, default=400.0,
                        help="canrig is measured again with both daemons' --busy-poll-us this long "
                             "(default: %(default)s; 0: only without busy-polling)")
    parser.add_argument("--no-wire-timing", dest="wire_timing", action="store_false",
                        help="skip the realtime run with the emulator's --wire-timing")
    parser.add_argument("--interface", action="append", help="transport(s) to measure (default: canrig's default and udp_multicast)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--output", help="also write the JSON here")
    return parser


def bus_flags(config: dict) -> list[str]:
    flags = ["--interface", config["interface"], "--channel", str(config["channel"])]
    return flags + (["--port", str(config["port"])] if config.get("port") else [])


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


def run_pair(bus_config: dict, pacing: str, args: argparse.Namespace, duration: float, workdir: Path,
             busy_poll_us: float, emulator_flags: tuple[str, ...] = ()) -> tuple[dict, dict, dict]:
    """Emulator and controller daemons on `bus_config`, the step job for `duration`; the job's
    results, the emulator's report, and each daemon's CPU over the job (fraction of a core)."""
    stem = f"{bus_config['interface']}_{pacing}_poll{busy_poll_us:g}{''.join(emulator_flags).replace('-', '_')}"
    common = ["--pacing", pacing, "--period", str(args.period)]
    poll = ["--busy-poll-us", str(busy_poll_us)] if busy_poll_us else []
    emulator_config, base_controller_config = TIMING_CONFIGS[pacing]
    # The job's length lives in a config of its own, not in the request: the step's duration
    # signal holds 25.5 s at most, and the benchmark runs longer than that.
    controller_config = workdir / f"controller_{stem}.toml"
    controller_config.write_text(f'extends = "{base_controller_config}"\n\n[scenario]\nduration_s = {duration!r}\n')
    emulator_json = workdir / f"emulator_{stem}.json"
    emulator_args = ["--config", str(emulator_config), *common, *poll, *emulator_flags, "--results", str(emulator_json)]
    daemons = Daemons(workdir, stem, emulator_args, controller_config, [*common, *poll], bus_flags(bus_config))
    try:
        with daemons as host:
            host.wait_ready()
            processes = {"controller": daemons.controller, "emulator": daemons.emulator}
            samples: list[tuple[float, dict[str, float]]] = []  # (clock, CPU s) at each status while running

            def sample_while_running(status) -> None:
                if status.job_counter == counter and status.state == "running":
                    samples.append((time.monotonic(), {n: process_cpu_s(p.pid) for n, p in processes.items()}))

            counter = host.send("step")  # duration 0: the config's
            status = host.wait(lambda s: s.job_counter == counter and s.state in ("done", "fault"),
                               120 + 30 * duration, f"ending job {counter}", sample_while_running)
    except HostError as exc:
        raise RuntimeError(f"{stem}: {exc}") from None
    if status.state != "done":
        raise RuntimeError(f"{stem}: the job ended in {status.state} ({status.error}); see {workdir}")
    results = json.loads((daemons.job_folder(status.job_counter, "step") / "results.json").read_text())
    return results, json.loads(emulator_json.read_text()), cpu_while_running(samples)


def machine_steal_s() -> float | None:
    """CPU seconds the hypervisor has taken from this machine's vCPUs since boot (the `steal`
    column of /proc/stat); None where the kernel does not count it."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def stolen_fraction(run: Callable[[], dict]) -> dict:
    """run()'s figures with the share of the machine's CPU time stolen meanwhile: on a VM a
    stolen vCPU stops both daemons' loops for milliseconds, which no code of ours can cut."""
    steal0, t0 = machine_steal_s(), time.monotonic()
    figures = run()
    steal1, elapsed = machine_steal_s(), time.monotonic() - t0
    stolen = None if steal0 is None or steal1 is None else (steal1 - steal0) / (elapsed * (os.cpu_count() or 1))
    return {**figures, "stolen_fraction": stolen}


def cpu_while_running(samples: list[tuple[float, dict[str, float]]]) -> dict[str, float | None]:
    """Each process's CPU from the job's first running status to its last (a status period
    apart at best), as a fraction of one core."""
    if len(samples) < 2 or samples[-1][0] <= samples[0][0]:
        return {"controller": None, "emulator": None}
    (t0, first), (t1, last) = samples[0], samples[-1]
    return {name: (last[name] - first[name]) / (t1 - t0) for name in first}


def realtime_figures(results: dict, emulator: dict, cpu: dict) -> dict:
    cycle = results["cycle_time"]
    percent = 100.0 / (cycle["cycles"] or 1)
    links = emulator.get("links", {})
    return {
        "outcome": results["outcome"], "reason": results["reason"], "cycles": cycle["cycles"],
        "sync_lateness_s": cycle["sync_lateness_s"], "busy_s": cycle["busy_s"],
        "deadline_misses": cycle["deadline_misses"], "deadline_miss_percent": cycle["deadline_misses"] * percent,
        "incomplete_feedback_cycles": cycle["incomplete_feedback_cycles"],
        "incomplete_feedback_percent": cycle["incomplete_feedback_cycles"] * percent,
        "skipped_slots": cycle.get("skipped_slots"),
        "late_start_misses": cycle.get("late_start_misses"),
        "missed_cycles": cycle.get("missed_cycles", []),  # the first few misses with their links
        "links": {
            "controller: SYNC sent to first answer": cycle["links"]["sync_to_first_feedback_s"],
            "controller: first answer to last needed": cycle["links"]["feedback_burst_s"],
            "controller: last answer to commands sent": cycle["links"]["feedback_to_commands_s"],
            "emulator: SYNC received to first answer sent": links.get("sync_to_first_answer_s"),
            "emulator: the answers' burst": links.get("burst_s"),
        },
        "emulator_early_syncs": links.get("early_syncs"),
        "command_delay_after_sync_s": emulator.get("command_delay_after_sync_s"),
        "modelled_bus": modelled_bus_figures(emulator.get("bus_model") or {}),
        "cpu_fraction": cpu,
    }


def modelled_bus_figures(model: dict) -> dict:
    """The realtime bus model's verdict on the run: would the machine's bus have carried it."""
    latency = model.get("latency_us") or {}
    commands = {name: figures for name, figures in latency.items() if name.endswith("_Command") and figures}
    return {
        "load_percent_per_cycle": model.get("load_percent_per_cycle"),
        "frames_lost": sum((model.get("frames_lost") or {}).values()),
        "command_latency_max_us": max((figures["max"] for figures in commands.values()), default=None),
        "command_latency_p50_us": max((figures["p50"] for figures in commands.values()), default=None),
    }


def lockstep_figures(results: dict, _emulator: dict, cpu: dict) -> dict:
    cycle = results["cycle_time"]
    return {"outcome": results["outcome"], "reason": results["reason"], "cycles": cycle["cycles"],
            "real_time_factor": cycle["real_time_factor"], "wall_per_cycle_s": cycle["busy_s"], "cpu_fraction": cpu}


def verdicts(floor: dict, realtime: dict, lockstep: dict | None) -> dict[str, bool | None]:
    """Issue 11's figures, met or not (None where a figure is missing)."""

    def ratio(a: float | None, b: float | None) -> float | None:
        return None if a is None or b is None else a / max(b, 1e-12)

    def within(value: float | None, bound: float) -> bool | None:
        return None if value is None else value <= bound

    miss, incomplete = realtime["deadline_miss_percent"], realtime["incomplete_feedback_percent"]
    floor_miss = max(floor["deadline_miss_percent"], 0.05)  # a floor of 0 misses: count 1 in 2000
    floor_incomplete = max(floor["incomplete_feedback_percent"], 0.05)
    busy = realtime["busy_s"] or {}
    return {
        "deadline misses <= 2x floor and < 1 %": within(miss, min(TARGETS["miss_over_floor"] * floor_miss, TARGETS["miss_percent"])),
        "incomplete cycles <= 2x floor and < 1 %": within(incomplete, min(TARGETS["miss_over_floor"] * floor_incomplete, TARGETS["miss_percent"])),
        "SYNC lateness p99 <= 1.5x floor": within(ratio((realtime["sync_lateness_s"] or {}).get("p99"),
                                                        (floor["sync_lateness_s"] or {}).get("p99")), TARGETS["lateness_p99_over_floor"]),
        "controller busy p50 < 300 us": within(busy.get("p50"), TARGETS["busy_p50_s"]),
        "controller busy p99 < 600 us": within(busy.get("p99"), TARGETS["busy_p99_s"]),
        "lockstep >= 5x real time": None if lockstep is None or lockstep["real_time_factor"] is None
        else lockstep["real_time_factor"] >= TARGETS["lockstep_real_time_factor"],
    }


def measure_transport(interface: str | None, args: argparse.Namespace, workdir: Path) -> dict:
    name = resolve_bus_config(interface)["interface"]
    print(f"canrig benchmark: {name}: floor loop, {args.realtime_seconds:g} s", file=sys.stderr, flush=True)
    floor = stolen_fraction(lambda: floor_loop(bus_config_for(interface), args.period, args.realtime_seconds))
    runs = {}
    for poll_us in [0.0] + ([args.busy_poll_us] if args.busy_poll_us else []):
        label = f"canrig, busy-poll {poll_us:g} us" if poll_us else "canrig"
        print(f"canrig benchmark: {name}: {label}: realtime run, {args.realtime_seconds:g} s", file=sys.stderr, flush=True)
        realtime = stolen_fraction(lambda: realtime_figures(*run_pair(
            bus_config_for(interface), "realtime", args, args.realtime_seconds, workdir, poll_us)))
        print(f"canrig benchmark: {name}: {label}: lockstep run, {args.lockstep_seconds:g} simulated s",
              file=sys.stderr, flush=True)
        lockstep = lockstep_figures(*run_pair(bus_config_for(interface), "lockstep", args, args.lockstep_seconds,
                                              workdir, poll_us))
        runs[label] = {"busy_poll_us": poll_us, "realtime": realtime, "lockstep": lockstep,
                       "targets": verdicts(floor, realtime, lockstep)}
    if args.wire_timing:  # realtime only: lockstep has no wall-clock wire
        label = "canrig, wire timing"
        print(f"canrig benchmark: {name}: {label}: realtime run, {args.realtime_seconds:g} s", file=sys.stderr, flush=True)
        realtime = stolen_fraction(lambda: realtime_figures(*run_pair(
            bus_config_for(interface), "realtime", args, args.realtime_seconds, workdir, 0.0, ("--wire-timing",))))
        runs[label] = {"busy_poll_us": 0.0, "realtime": realtime, "lockstep": None,
                       "targets": verdicts(floor, realtime, None)}
    return {"interface": name, "floor": floor, "canrig": runs}


def benchmark(args: argparse.Namespace) -> dict:
    sleep = sleep_floor(args.period, args.sleep_seconds)
    with tempfile.TemporaryDirectory(prefix="canrig-bench-") as tmp:
        transports = [measure_transport(i, args, Path(tmp)) for i in (args.interface or TRANSPORTS)]
    return {
        "period_s": args.period,
        "realtime_seconds": args.realtime_seconds,
        "machine": {"cpus": os.cpu_count(), "load_average": [round(x, 2) for x in os.getloadavg()],
                    "python": sys.version.split()[0]},
        "sleep_loop_lateness_s": sleep,
        "transports": transports,
    }


# ---- the table -------------------------------------------------------------------------------


def us(seconds: float | None) -> str:
    return "n/a" if seconds is None else f"{seconds * 1e6:.0f}"


def p50_p99(d: dict | None) -> str:
    d = d or {}
    return f"{us(d.get('p50')):>6} / {us(d.get('p99')):>6} us"


def pct(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f} %"


def cpu_text(cpu: dict) -> str:
    return " / ".join("n/a" if value is None else f"{100 * value:.0f}" for value in cpu.values()) + " %"


def load_text(model: dict) -> str:
    load = model.get("load_percent_per_cycle") or {}
    return "n/a" if not load else f"{load['p50']:.1f} / {load['max']:.1f} %"


def latency_text(model: dict) -> str:
    p50, worst = model.get("command_latency_p50_us"), model.get("command_latency_max_us")
    return "n/a" if p50 is None else f"{p50:.0f} / {worst:.0f} us"


def stolen_text(figures: dict) -> str:
    stolen = figures.get("stolen_fraction")
    return "n/a" if stolen is None else f"{100 * stolen:.1f} %"


def transport_table(t: dict) -> list[str]:
    floor, runs = t["floor"], list(t["canrig"].items())

    def row(name: str, floor_cell: str, cell: Callable[[dict], str]) -> str:
        return f"  {name:<44} {floor_cell:>18}" + "".join(f"   {cell(run):>24}" for _, run in runs)

    rows = [f"{t['interface']}: " + "; ".join(
        f"{label}: realtime {run['realtime']['cycles']} cycles, {run['realtime']['outcome']}" for label, run in runs)]
    rows.append(f"  {'':<44} {'floor':>18}" + "".join(f"   {label:>24}" for label, _ in runs))
    rows.append(row("deadline misses", pct(floor["deadline_miss_percent"]), lambda r: pct(r["realtime"]["deadline_miss_percent"])))
    rows.append(row("  of them, SYNC sent > half a period late", f"{floor['late_start_misses']} of {floor['deadline_misses']}",
                    lambda r: f"{r['realtime']['late_start_misses']} of {r['realtime']['deadline_misses']}"))
    rows.append(row("incomplete-feedback cycles", pct(floor["incomplete_feedback_percent"]),
                    lambda r: pct(r["realtime"]["incomplete_feedback_percent"])))
    rows.append(row("SYNC lateness p50 / p99", p50_p99(floor["sync_lateness_s"]), lambda r: p50_p99(r["realtime"]["sync_lateness_s"])))
    rows.append(row("busy: SYNC sent to commands sent p50 / p99", p50_p99(floor["busy_s"]), lambda r: p50_p99(r["realtime"]["busy_s"])))
    rows.append(row("CPU, % of a core: controller / emulator side", cpu_text(floor["cpu_fraction"]),
                    lambda r: cpu_text(r["realtime"]["cpu_fraction"])))
    rows.append(row("CPU stolen by the hypervisor, % of the machine", stolen_text(floor),
                    lambda r: stolen_text(r["realtime"])))
    rows.append("  critical path, per cycle p50 / p99:")
    for name in runs[0][1]["realtime"]["links"]:
        rows.append(f"    {name:<42} {'':>18}" + "".join(f"   {p50_p99(run['realtime']['links'][name]):>24}" for _, run in runs))
    model = "modelled bus (realtime): "
    rows.append(row(model + "load per cycle p50 / max", "", lambda r: load_text(r["realtime"]["modelled_bus"])))
    rows.append(row(model + "frames lost", "", lambda r: str(r["realtime"]["modelled_bus"]["frames_lost"])))
    rows.append(row(model + "commands' latency p50 / max", "", lambda r: latency_text(r["realtime"]["modelled_bus"])))
    rows.append(row("lockstep: real-time factor", "", lambda r: "n/a" if r["lockstep"] is None or r["lockstep"]["real_time_factor"] is None
                    else f"{r['lockstep']['real_time_factor']:.2f}"))
    rows.append(row("lockstep: wall per cycle p50 / p99", "", lambda r: "n/a" if r["lockstep"] is None
                    else p50_p99(r["lockstep"]["wall_per_cycle_s"])))
    rows.append(row("lockstep: CPU, % of a core: controller / emulator", "", lambda r: "n/a" if r["lockstep"] is None
                    else cpu_text(r["lockstep"]["cpu_fraction"])))
    for label, run in runs:
        rows.append(f"  targets (issue 11), {label}: " + "; ".join(
            f"{name}: {'met' if ok else 'NOT met' if ok is not None else 'n/a'}" for name, ok in run["targets"].items()))
    return rows


def table(report: dict) -> str:
    m = report["machine"]
    lines = [f"canrig loop benchmark: period {report['period_s'] * 1e3:g} ms, {report['realtime_seconds']:g} s realtime,"
             f" {m['cpus']} CPUs, load {m['load_average']}, Python {m['python']}",
             f"sleep-only loop lateness p50 / p99: {p50_p99(report['sleep_loop_lateness_s'])}"]
    for t in report["transports"]:
        lines += transport_table(t)
    return "\n".join(lines)


def _exit_on_sigterm(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)  # unwinds through the finally blocks that stop the children


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        report = benchmark(args)
    except KeyboardInterrupt:
        return 130
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f"canrig benchmark: error: {exc}", file=sys.stderr)
        return 1
    text = json.dumps(report, indent=2)
    if args.output:
        Path(args.output).write_text(text + "\n")
    print(text if args.json else table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
