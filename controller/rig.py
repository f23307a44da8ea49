"""What a controller-side rig folder (controller/rigs/<rig>/) offers the spine.

A rig registers one `ControllerRig` in controller/rigs/__init__.py: its controller program (the
loop with its law and scenario, which `canrig-controller` runs for a config of that rig) and its
identification (the experiments, the model check and the outputs, which the rig-independent
`canrig-identify-controller` runs). The spine calls these and never names a rig.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Callable

from canwire.pacing import Pacing
from controller.bus_io import ControllerBus
from controller.config import BusMap
from controller.identification.config import ExcitationPlan
from controller.identification.run import Identified

StopRequested = Callable[[], bool]


@dataclass(frozen=True)
class Identification:
    """A rig's frequency-response identification through the bus."""

    # Adds the rig's own flags to the identification parser; returns their dests (None when not given).
    add_arguments: Callable[[argparse.ArgumentParser], tuple[str, ...]]
    # Reads and checks the rig's controller and identification configs: every problem fails here.
    load: Callable[[argparse.Namespace], tuple[BusMap, ExcitationPlan]]
    describe: Callable[[BusMap, ExcitationPlan], str]  # one log line: what is about to be excited
    run: Callable[[BusMap, ExcitationPlan, ControllerBus, Pacing, StopRequested], list[Identified]]
    # Writes JSON, CSV and plots under args.out; returns the report (with "passed").
    write: Callable[[argparse.Namespace, BusMap, ExcitationPlan, Pacing, list[Identified], ControllerBus], dict]


@dataclass(frozen=True)
class ControllerRig:
    name: str
    title: str  # for help texts and logs, e.g. "fine stage (paper 000)"
    controller_main: Callable[[list[str] | None], int]  # the rig's controller program
    identification: Identification
