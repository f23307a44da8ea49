"""What every run's results report: outcome, cycle-time statistics, frame counts, bus load; the trace as CSV."""

from __future__ import annotations

import csv
from pathlib import Path

from controller.bus_io import ControllerBus
from controller.config import BusMap
from controller.evaluation.metrics import bus_load, distribution
from controller.loop import Pacing, RunResult, Trace

def common_results(config: BusMap, pacing: Pacing, run: RunResult, bus: ControllerBus) -> dict:
    """What every rig's results report: outcome, cycle times, frames, emergencies, bus load."""
    return {
        "pacing": pacing.value,
        "period_s": config.timing.period_s,
        "outcome": run.outcome.value,
        "reason": run.reason,
        "cycle_time": _cycle_time(config, pacing, run),
        "frames": bus.codec.stats.as_dict(),
        **emcy_report(run.emergencies),
        "bus_load": _bus_load(config, run, bus),
        "initial_state": _initial_state(run.trace),
    }


def _initial_state(trace: Trace) -> dict | None:
    """What the first cycle measured and what the plant truly was (the evaluation frames):
    where the run started from (a daemon's job starts where the last one left the rig)."""
    if not trace.t:
        return None
    return {"measured": {role: values[0] for role, values in trace.measured.items()},
            "true": {role: values[0] for role, values in trace.true.items()}}


EMCY_NO_ERROR = 0x0000  # CiA 301: the EMCY a node sends when its error is reset ("no error")


def emcy_report(emcy_frames: list[tuple[str, int, int]]) -> dict:
    """The run's EMCY frames (drive, code, register) as the results give them: the emergencies,
    and apart from them the error resets (code 0x0000), which report that an error is gone."""
    return {
        "emergencies": [{"drive": role, "error_code": f"0x{code:04x}", "error_register": f"0x{reg:02x}"}
                        for role, code, reg in emcy_frames if code != EMCY_NO_ERROR],
        "error_resets": [role for role, code, _ in emcy_frames if code == EMCY_NO_ERROR],
    }


def _cycle_time(config: BusMap, pacing: Pacing, run: RunResult) -> dict:
    timing = run.timing
    simulated_s = timing.cycles * config.timing.period_s
    report = {
        "cycles": timing.cycles,
        "wall_s": timing.wall_s,
        "simulated_s": simulated_s,
        "real_time_factor": simulated_s / timing.wall_s if timing.wall_s > 0 else None,
        "busy_s": distribution(timing.cycle_busy_s),
        "incomplete_feedback_cycles": timing.incomplete_feedback,
        "late_frames": timing.late_frames,
        "late_frames_recorded": timing.late_frames_recorded,  # of their values, those in the trace at their SYNC's row
        "links": {
            "sync_to_first_feedback_s": distribution(timing.sync_to_first_feedback_s),
            "feedback_burst_s": distribution(timing.feedback_burst_s),
            "feedback_to_commands_s": distribution(timing.feedback_to_commands_s),
        },
    }
    if pacing is Pacing.REALTIME:
        report["sync_lateness_s"] = distribution(timing.sync_lateness_s)
        report["deadline_misses"] = timing.deadline_misses
        report["skipped_slots"] = timing.skipped_slots
        report["late_start_misses"] = timing.late_start_misses  # SYNC sent over half a period late
        report["missed_cycles"] = timing.missed_cycles  # the first few, with their links
    return report


def _bus_load(config: BusMap, run: RunResult, bus: ControllerBus) -> dict:
    """Load on the declared bus of the frames this controller sent and received validly."""
    stats = bus.codec.stats
    # The daemon's status and heartbeat (and a host's requests) go by the wall clock, not per
    # cycle: in lockstep, which runs slower than real time, they would be over-counted. At their
    # 10 Hz each they add about 0.2 % of a 1 Mbit/s bus in real time.
    supervisory = set()
    if config.supervision is not None:
        s = config.supervision
        supervisory = {s.request_message, s.status_message, s.heartbeat_message}
    counts = {name: n for name, n in {**stats.rx, **stats.tx}.items() if name not in supervisory}
    bus_time_s = run.total_cycles * config.timing.period_s
    evaluation = {ref.message for ref in config.evaluation.values()}
    control_only = {name: n for name, n in counts.items() if name not in evaluation}
    if bus_time_s <= 0:
        return {"bus": config.bus.describe(), "percent": None, "percent_without_evaluation_frames": None}
    return {
        "bus": config.bus.describe(),
        "bus_time_s": bus_time_s,
        "percent": bus_load(counts, config.db, bus_time_s, config.bus),
        "percent_without_evaluation_frames": bus_load(control_only, config.db, bus_time_s, config.bus),
        "method": "worst-case bit stuffing (classic frames as can-utils canbusload counts them, "
                  "canframelen.c CFL_WORSTCASE; FD frames with their data phase at the data bitrate); "
                  "the control cycle's frames (not the supervisory status, heartbeat and requests)",
    }


def write_trace_csv(trace: Trace, path: str | Path) -> None:
    """One row per closed-loop cycle, full float precision (repr), for plots and determinism checks."""
    columns = (
        [("t", trace.t)]
        + [(f"ref_{k}", v) for k, v in trace.references.items()]
        + [(f"measured_{k}", v) for k, v in trace.measured.items()]
        + [(f"true_{k}", v) for k, v in trace.true.items()]
        + [(f"command_{k}", v) for k, v in trace.commands.items()]
        + [(f"actual_{k}", v) for k, v in trace.actuals.items()]
        + [("fresh", [int(f) for f in trace.fresh])]
    )
    write_columns_csv(columns, path)


def write_columns_csv(columns: list[tuple[str, list]], path: str | Path) -> None:
    """Named columns of equal length as a CSV file with a header row."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(name for name, _ in columns)
        writer.writerows(zip(*(values for _, values in columns)))
