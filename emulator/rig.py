"""What every emulated rig shares: drives and a plant advanced on a fixed grid of ticks, and
the `RigKind` a rig folder (emulator/rigs/<rig>/) registers in emulator/rigs/__init__.py.

No bus here: the node I/O layer hands decoded commands in and reads samples out. Time is
always an argument. The plant is integrated on a fixed internal grid of `substeps` ticks
per control period; a command takes effect at the first tick at or after its apply time,
as a real drive's current loop picks up a new setpoint at its next internal cycle. A rig
class supplies only its physics: how to advance the plant over ticks with the drives'
outputs held, and what its sensors see.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

from canwire.config import Section
from emulator.drives.cia402 import Drive, Emergency

if TYPE_CHECKING:  # the config module looks rigs up in the registry, which imports this one
    from emulator.config import EmulatorConfig


@dataclass(frozen=True)
class PlantSample:
    """What the sensors see at one instant, unquantised (the node I/O quantises)."""

    t: float
    values: dict[str, float]  # quantity -> value, e.g. {"x_m": ..., "theta_y": ...}


class TickedRig:
    def __init__(self, config: EmulatorConfig):
        self.tick_s = config.period_s / config.substeps
        self._drive_configs = {d.name: (d.limit, d.watchdog_cycles, config.period_s) for d in config.drives}
        self.drives = {name: Drive(*args) for name, args in self._drive_configs.items()}
        self._input_of = {d.name: d.plant_input for d in config.drives}
        self._watchdog_ticks = config.substeps  # drives check their watchdog once per period
        self.tick = 0
        self._pending: list[tuple[int, int, str, int, float]] = []  # (tick, seq, drive, cw, setpoint)
        self._sequence = itertools.count()
        self._emergencies: list[tuple[str, Emergency]] = []
        # Injected faults on the plant, on ticks like commands: (tick, seq, kind, name, value), a
        # load on a plant input beside its drive's output ("load": a change of it) or a plant
        # parameter ("parameter": its new value); and the load each input carries now.
        self._plant_events: list[tuple[int, int, str, str, float]] = []
        self._load = {d.plant_input: 0.0 for d in config.drives}
        self._update_drives()  # power-up: NOT_READY_TO_SWITCH_ON -> SWITCH_ON_DISABLED

    # ---- what a rig class provides -------------------------------------------------------

    # The plant parameters a fault may change mid-run (emulator/faults.py): none unless the rig says.
    CHANGEABLE_PARAMETERS: tuple[str, ...] = ()

    def _set_parameter(self, name: str, value: float) -> None:
        """From this tick on the plant has `name` = value (one of CHANGEABLE_PARAMETERS)."""
        raise NotImplementedError

    def parameter(self, name: str) -> float:
        """The plant parameter's value now (one of CHANGEABLE_PARAMETERS)."""
        raise NotImplementedError

    @classmethod
    def check_parameter(cls, config: EmulatorConfig, name: str, value: float) -> None:
        """ValueError if the plant cannot have `name` = value (a fault's change, checked at start)."""
        raise ValueError(f"this rig's plant takes no parameter change ({name})")

    def _integrate(self, n_ticks: int, inputs: dict[str, float]) -> None:
        """Advance the plant n_ticks ticks with the plant inputs held."""
        raise NotImplementedError

    def _values(self) -> dict[str, float]:
        """The quantities the rig's sensors see now."""
        raise NotImplementedError

    def drive_actual(self, drive: str) -> float:
        """What a drive's feedback reports as its actual value: by default its output (a torque
        or force drive's setpoint as applied); a position-mode drive reports its encoder."""
        return self.drives[drive].output()

    # ---- the shared part -----------------------------------------------------------------

    @property
    def t(self) -> float:
        return self.tick * self.tick_s

    def ticks_at(self, t: float) -> int:
        """The first tick at or after time t (with a guard against float round-off)."""
        return math.ceil(t / self.tick_s - 1e-9)

    def schedule_command(self, t_apply: float, drive: str, controlword: int, setpoint: float) -> None:
        """A valid command for `drive`, to take effect at t_apply (never in the past)."""
        tick = max(self.ticks_at(t_apply), self.tick)
        heapq.heappush(self._pending, (tick, next(self._sequence), drive, controlword, setpoint))

    def fault_drive(self, name: str, emergency: Emergency) -> None:
        """A drive's own fault (an injected one): its fault reaction now, and its EMCY out of
        the next advance_to at once, not at the drive's next periodic update."""
        drive = self.drives[name]
        drive.fault(emergency)
        self._emergencies.extend((name, e) for e in drive.update(self.t))

    def schedule_plant_event(self, t: float, kind: str, name: str, value: float | None) -> None:
        """From rig time t on (scheduled before the plant is integrated past t): a "load" event,
        plant input `name` carrying `value` more beside its drive's output (a load disturbance);
        a "parameter" event, the plant's parameter `name` at `value` (None: the rig's own now)."""
        if kind == "parameter" and value is None:
            value = self.parameter(name)
        tick = max(self.ticks_at(t), self.tick)
        heapq.heappush(self._plant_events, (tick, next(self._sequence), kind, name, value))

    def advance_to(self, t: float) -> list[tuple[str, Emergency]]:
        """Integrate up to time t, applying due commands; returns the emergencies raised."""
        target = max(self.ticks_at(t), self.tick)
        while self.tick < target:
            self._apply_due_commands()
            next_check = (self.tick // self._watchdog_ticks + 1) * self._watchdog_ticks
            next_event = min(self._pending[0][0] if self._pending else target,
                             self._plant_events[0][0] if self._plant_events else target)
            stop = min(target, next_check, max(next_event, self.tick + 1))
            self._integrate(stop - self.tick, self._inputs())
            self.tick = stop
            if self.tick % self._watchdog_ticks == 0:
                self._update_drives()
        self._apply_due_commands()
        emergencies, self._emergencies = self._emergencies, []
        return emergencies

    def reboot_drive(self, name: str) -> None:
        """A drive node's reset (CiA 301 reset node): its CiA 402 state machine starts again from
        power-up with no command pending, faults cleared; the plant it drives is untouched."""
        self.drives[name] = drive = Drive(*self._drive_configs[name])
        self._pending = [entry for entry in self._pending if entry[2] != name]
        heapq.heapify(self._pending)
        self._emergencies.extend((name, e) for e in drive.update(self.t))

    def sample(self) -> PlantSample:
        return PlantSample(t=self.t, values=self._values())

    def _apply_due_commands(self) -> None:
        while self._pending and self._pending[0][0] <= self.tick:
            _, _, drive, controlword, setpoint = heapq.heappop(self._pending)
            self.drives[drive].on_command(self.t, controlword, setpoint)
        while self._plant_events and self._plant_events[0][0] <= self.tick:
            _, _, kind, name, value = heapq.heappop(self._plant_events)
            if kind == "load":
                self._load[name] += value
            else:
                self._set_parameter(name, value)

    def _update_drives(self) -> None:
        for name, drive in self.drives.items():
            self._emergencies.extend((name, e) for e in drive.update(self.t))

    def _inputs(self) -> dict[str, float]:
        inputs = {self._input_of[name]: drive.output() for name, drive in self.drives.items()}
        for plant_input, load in self._load.items():
            if load:  # none without a disturbance: the inputs stay the drives' outputs, bit for bit
                inputs[plant_input] += load
        return inputs


@dataclass(frozen=True)
class RigKind:
    """What an emulator config's `rig` selects: the plant's inputs (one drive each), what its
    sensors can report, how its plant parameters are read, and the rig class that runs it."""

    plant_inputs: tuple[str, ...]
    quantities: tuple[str, ...]
    load_plant: Callable[[Section], Any]  # the config's top table -> that rig's plant setup
    rig_class: Callable[[EmulatorConfig], TickedRig]
    # Inputs whose actuator a config may leave out (the backlash pair's second slave motor: the
    # paper's conventional configuration has one), each with the quantities that exist only
    # with that actuator (its encoder, its gear train's torque); every other input needs its drive.
    optional_inputs: dict[str, tuple[str, ...]] = field(default_factory=dict)
    # The emulator config's top-level keys its load_plant reads (beside the spine's): any other
    # key there is refused, so that a misspelt one fails at start instead of being ignored.
    config_keys: tuple[str, ...] = ("plant",)
