"""The fine stage's part of an emulator config: Table 1 (the `plant` file) and the VCM heights."""

from __future__ import annotations

from dataclasses import dataclass

from canwire.config import Section, parameters_named_by
from emulator.rigs.fine_stage.physics import FineStagePhysicsParams


@dataclass(frozen=True)
class FineStageSetup:
    """Paper 000's fine stage: Table 1 and where the two x VCMs sit."""

    params: FineStagePhysicsParams
    actuator_heights: tuple[float, float]


def load_fine_stage_setup(top: Section) -> FineStageSetup:
    params = parameters_named_by(top, "plant", FineStagePhysicsParams.from_mapping)
    geometry = top.section("geometry").only("L_fx1", "L_fx2")
    return FineStageSetup(params, (geometry.get("L_fx1", float), geometry.get("L_fx2", float)))
