"""Drake LeafSystems: plants, observation noise, the goal-switching agent, the intention estimator."""

from oip_drake.systems.agent import GoalSwitchingAgent
from oip_drake.systems.estimator import STATUS_CODES, STATUS_FIELDS, IntentionEstimator
from oip_drake.systems.noise import ObservationNoise
from oip_drake.systems.plant import ModelPlant, ModelPlant_, QuadrotorPlant, QuadrotorPlant_

__all__ = [
    "STATUS_CODES", "STATUS_FIELDS", "GoalSwitchingAgent", "IntentionEstimator", "ModelPlant",
    "ModelPlant_", "ObservationNoise", "QuadrotorPlant", "QuadrotorPlant_",
]  # fmt: skip
