"""Drake LeafSystems: the plant, observation noise, the goal-switching agent, the intention estimator."""

from oip_drake.systems.agent import GoalSwitchingAgent
from oip_drake.systems.estimator import STATUS_CODES, STATUS_FIELDS, IntentionEstimator, UpdateProfile
from oip_drake.systems.noise import ObservationNoise
from oip_drake.systems.plant import (
    ModelPlant,
    ModelPlant_,
    get_plant_parameters,
    make_plant,
    plant_takes_defaults,
    set_plant_parameters,
    set_plant_state,
)

__all__ = [
    "STATUS_CODES", "STATUS_FIELDS", "GoalSwitchingAgent", "IntentionEstimator", "ModelPlant",
    "ModelPlant_", "ObservationNoise", "UpdateProfile", "get_plant_parameters", "make_plant",
    "plant_takes_defaults", "set_plant_parameters", "set_plant_state",
]  # fmt: skip
