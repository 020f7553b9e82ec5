"""Registered control models, by name: ``get_model("quadrotor")``, and :func:`register_model` for yours."""

from __future__ import annotations

import functools
from collections.abc import Callable

from oip_drake.model import ControlModel
from oip_drake.models.drake_system import DrakeSystemError, DrakeSystemModel, from_drake_system
from oip_drake.models.ground_robot import GroundRobot
from oip_drake.models.point_mass import PlanarPointMass
from oip_drake.models.quadrotor import Quadrotor
from oip_drake.models.quadrotor_hardware import QuadrotorHardware


@functools.cache
def drake_quadrotor() -> DrakeSystemModel:
    """Drake's own 12-state quadrotor (``pydrake.examples.QuadrotorPlant``, state [x, y, z, roll,
    pitch, yaw, their rates], input the four propeller forces), goal its position.

    Final cost 10 ||r - r_g||^2 + 5 ||rpy||^2 + 1 ||r'||^2 + 1 ||rpy'||^2, running cost
    0.1 ||u||^2; no dynamics parameter is unknown (the plant keeps its mass and inertia as
    constants, not as Context parameters).
    """
    from pydrake.examples import QuadrotorPlant

    plant = QuadrotorPlant()
    plant.set_name("QuadrotorPlant")
    hover = plant.m() * plant.g() / 4
    return from_drake_system(
        plant,
        name="drake-quadrotor",
        goal_state_indices=(0, 1, 2),
        final_blocks={
            "w_r": ((0, 1, 2), 10.0),
            "w_rpy": ((3, 4, 5), 5.0),
            "w_v": ((6, 7, 8), 1.0),
            "w_rpy_rate": ((9, 10, 11), 1.0),
        },
        velocity_state_indices=(6, 7, 8),
        input_weight=0.1,
        nominal_input=[hover] * 4,
    )


@functools.cache
def drake_acrobot() -> DrakeSystemModel:
    """Drake's acrobot (``pydrake.examples.AcrobotPlant``, state [theta1, theta2, theta1',
    theta2'], input the elbow torque), goal its two joint angles.

    Unknown dynamics parameters: the masses m1, m2 and the lengths l1, lc1, lc2 (the link-2
    length l2 does not enter the equations of motion). Final cost 10 ||q - q_g||^2 + 1 ||q'||^2,
    running cost 0.1 u^2.
    """
    from pydrake.examples import AcrobotPlant

    plant = AcrobotPlant()
    plant.set_name("AcrobotPlant")
    return from_drake_system(
        plant,
        name="drake-acrobot",
        parameters={"m1": (0, 0), "m2": (0, 1), "l1": (0, 2), "lc1": (0, 4), "lc2": (0, 5)},
        goal_state_indices=(0, 1),
        final_blocks={"w_q": ((0, 1), 10.0), "w_qdot": ((2, 3), 1.0)},
        velocity_state_indices=(2, 3),
        input_weight=0.1,
        position_unit="rad",
    )


_REGISTRY: dict[str, Callable[[], ControlModel]] = {
    "quadrotor": Quadrotor,
    "point-mass": PlanarPointMass,
    "quadrotor-hardware": QuadrotorHardware,
    "ground-robot": GroundRobot,
    "drake-quadrotor": drake_quadrotor,
    "drake-acrobot": drake_acrobot,
}


def register_model(name: str, factory: Callable[[], ControlModel]) -> None:
    """Makes ``factory()`` available as ``get_model(name)`` (and in scenario files).

    Args:
        name: the registry name (replaces a model registered under it before).
        factory: a callable without arguments that returns a new model, e.g. the model class.
    """
    if not (isinstance(name, str) and name):
        raise ValueError(f"name: expected a non-empty string, got {name!r}")
    if not callable(factory):
        raise TypeError(f"factory: expected a callable that returns a ControlModel, got {factory!r}")
    _REGISTRY[name] = factory


def model_names() -> list[str]:
    """The registered model names, sorted."""
    return sorted(_REGISTRY)


def get_model(name: str) -> ControlModel:
    """Returns an instance of the registered model ``name``; ValueError for an unknown name
    (models adapted from Drake systems are made once per process and shared: models are
    immutable)."""
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"model: unknown model {name!r}; known models: {', '.join(model_names())}") from None
    model = factory()
    if not isinstance(model, ControlModel):
        raise TypeError(f"model {name!r}: its factory returned {type(model).__name__}, not a ControlModel")
    return model


__all__ = [
    "ControlModel",
    "DrakeSystemError",
    "DrakeSystemModel",
    "GroundRobot",
    "PlanarPointMass",
    "Quadrotor",
    "QuadrotorHardware",
    "drake_acrobot",
    "drake_quadrotor",
    "from_drake_system",
    "get_model",
    "model_names",
    "register_model",
]
