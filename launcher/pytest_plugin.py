"""canrig's pytest plugin: a rig's two daemons for a user's own tests, faults included.

Installed with canrig (entry point `pytest11`), so any test suite in the same environment has
the `canrig_rig` fixture:

    def test_my_controller_stops_on_a_drive_fault(canrig_rig):
        rig = canrig_rig("fine_stage", faults=[
            {"kind": "drive_fault", "target": "vcm_x2", "at_s": 0.1, "error_code": 0x4210}])
        status, results = rig.job("move", target=10e-6, duration=0.4)
        assert status.error == "drive_fault"

Each call starts an emulator and a controller daemon on a lean-bus channel of their own (in
lockstep unless asked), the emulator playing the fault schedule (emulator/faults.py: the same
tables as a `--faults` TOML file, as dicts); both stop at the test's end.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterator

import pytest

from canwire.bus import fresh_bus_arguments
from launcher.host import Daemons, Host, Status

ROOT = Path(__file__).resolve().parent.parent
RIGS = ROOT / "rigs"


def schedule_toml(faults: list[dict[str, Any]], seed: int = 0) -> str:
    """A fault schedule as the emulator's --faults file reads it."""
    lines = [f"seed = {seed}"]
    for fault in faults:
        lines.append("\n[[fault]]")
        lines += [f"{key} = {_toml_value(value)}" for key, value in fault.items()]
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string is a JSON string
    if isinstance(value, (int, float)):
        return repr(value)
    raise TypeError(f"a fault's parameter must be a string or a number, got {value!r}")


class RigUnderTest:
    """Two running daemons and the host that asks them for jobs."""

    def __init__(self, daemons: Daemons, host: Host, out: Path):
        self.daemons, self.host, self.out = daemons, host, out
        self.emulator_report_path = out / "emulator.json"
        self._stopped = False

    def job(self, name: str, timeout_s: float = 300.0, **parameters: Any) -> tuple[Status, dict | None]:
        """Run one job; its final status and its results.json (None if it wrote none)."""
        status = self.host.run(name, timeout_s, **parameters)
        path = self.daemons.job_folder(status.job_counter, name) / "results.json"
        return status, json.loads(path.read_text()) if path.exists() else None

    def stop(self) -> dict | None:
        """Stop both daemons (SIGTERM); the emulator's report (frames, faults played, power-ups),
        None if it wrote none (it failed to start)."""
        if not self._stopped:
            self._stopped = True
            self.daemons.__exit__(None, None, None)
        path = self.emulator_report_path
        return json.loads(path.read_text()) if path.exists() else None


@pytest.fixture
def canrig_rig(tmp_path: Path) -> Iterator:
    """canrig_rig(rig="fine_stage", faults=(), seed=0, pacing="lockstep", emulator_config=None,
    controller_config=None, period=None) -> RigUnderTest: a rig's daemons for this test."""
    started: list[RigUnderTest] = []

    def start(rig: str = "fine_stage", faults: list[dict[str, Any]] = (), seed: int = 0, pacing: str = "lockstep",
              emulator_config: str | Path | None = None, controller_config: str | Path | None = None,
              period: float | None = None) -> RigUnderTest:
        out = tmp_path / f"canrig_{len(started)}"
        out.mkdir()
        common = ["--pacing", pacing] + (["--period", repr(period)] if period else [])
        emulator_args = ["--config", str(emulator_config or RIGS / rig / "emulator.toml"), *common,
                         "--results", str(out / "emulator.json")]
        if faults:
            (out / "faults.toml").write_text(schedule_toml(list(faults), seed))
            emulator_args += ["--faults", str(out / "faults.toml")]
        daemons = Daemons(out, rig, emulator_args, controller_config or RIGS / rig / "controller.toml", common,
                          fresh_bus_arguments())
        host = daemons.__enter__()
        rig_under_test = RigUnderTest(daemons, host, out)
        started.append(rig_under_test)
        host.wait_ready()
        return rig_under_test

    yield start
    for rig_under_test in started:
        rig_under_test.stop()
