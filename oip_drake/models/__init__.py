"""Registered control models, by name: ``get_model("quadrotor")``, and :func:`register_model` for yours."""

from __future__ import annotations

from collections.abc import Callable

from oip_drake.model import ControlModel
from oip_drake.models.ground_robot import GroundRobot
from oip_drake.models.point_mass import PlanarPointMass
from oip_drake.models.quadrotor import Quadrotor
from oip_drake.models.quadrotor_hardware import QuadrotorHardware

_REGISTRY: dict[str, Callable[[], ControlModel]] = {
    "quadrotor": Quadrotor,
    "point-mass": PlanarPointMass,
    "quadrotor-hardware": QuadrotorHardware,
    "ground-robot": GroundRobot,
}


def register_model(name: str, factory: Callable[[], ControlModel]) -> None:
    """Makes ``factory()`` available as ``get_model(name)`` (and in scenario files).

    Args:
        name: the registry name (replaces a model registered under it before).
        factory: a callable without arguments that returns a new model, e.g. the model class.
    """
    _REGISTRY[name] = factory


def model_names() -> list[str]:
    """The registered model names, sorted."""
    return sorted(_REGISTRY)


def get_model(name: str) -> ControlModel:
    """Returns a new instance of the registered model ``name``; ValueError for an unknown name."""
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"model: unknown model {name!r}; known models: {', '.join(model_names())}") from None
    return factory()


__all__ = [
    "ControlModel",
    "GroundRobot",
    "PlanarPointMass",
    "Quadrotor",
    "QuadrotorHardware",
    "get_model",
    "model_names",
    "register_model",
]
