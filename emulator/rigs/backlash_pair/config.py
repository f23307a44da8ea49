"""The backlash pair's part of an emulator config: the `plant` file's motors, gear, output, wall
and operator, and the config's `environment` (free motion, or the wall for the contact experiment)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from canwire.config import Section, load_toml
from emulator.physics.backlash import Load, Mesh, Rotor, Wall
from emulator.rigs.backlash_pair.physics import Master, Operator

ENVIRONMENTS = ("free", "wall")


@dataclass(frozen=True)
class BacklashPairSetup:
    master: Master
    slave_rotor: Rotor  # each slave motor (the pair is identical)
    mesh: Mesh  # each gear train
    load: Load  # the common output
    wall: Wall | None  # None: free motion
    operator: Operator


def load_backlash_pair_setup(top: Section) -> BacklashPairSetup:
    plant = load_toml(top.path_to("plant")).only("master", "slave_motor", "gear", "output", "wall", "operator")
    environment = top.choice("environment", ENVIRONMENTS)
    master = plant.section("master").only("inertia", "viscous")
    slave = plant.section("slave_motor").only("inertia", "viscous")
    gear = plant.section("gear").only("ratio", "backlash_deg", "stiffness", "damping")
    output = plant.section("output").only("inertia", "viscous", "coulomb", "coulomb_velocity")
    wall = plant.section("wall").only("angle_rad", "stiffness", "damping", "direction")
    operator = plant.section("operator").only("amplitude_rad", "frequency_hz", "stiffness", "damping")
    direction = wall.get("direction", int)
    if direction not in (-1, 1):
        raise wall.error("direction", f"must be 1 or -1 (the side the wall is on), got {direction}")
    return BacklashPairSetup(
        master=Master(master.positive("inertia"), master.non_negative("viscous")),
        slave_rotor=Rotor(slave.positive("inertia"), slave.non_negative("viscous")),
        mesh=Mesh(gear.positive("ratio"), math.radians(gear.positive("backlash_deg")), gear.positive("stiffness"),
                  gear.non_negative("damping")),
        load=Load(output.positive("inertia"), output.non_negative("viscous"), output.non_negative("coulomb"),
                  output.positive("coulomb_velocity")),
        wall=Wall(wall.get("angle_rad", float), wall.positive("stiffness"), wall.non_negative("damping"), direction)
        if environment == "wall" else None,
        operator=Operator(operator.non_negative("amplitude_rad"), operator.positive("frequency_hz"),
                          operator.non_negative("stiffness"), operator.non_negative("damping")),
    )
