"""The simulated agent's plant: one generic discrete-time system for any ControlModel.

:class:`ModelPlant` steps a :class:`~oip_drake.model.ControlModel`'s own dynamics code. A model
adapted from a Drake system (:func:`oip_drake.models.from_drake_system`) brings its own plant,
the Drake system itself; :func:`make_plant`, :func:`set_plant_parameters` and
:func:`set_plant_state` work with either kind.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector_, LeafSystem_, System
from pydrake.systems.scalar_conversion import TemplateSystem

from oip_drake.model import ControlModel, check_model
from oip_drake.systems.lifetime import weak_method
from oip_drake.validation import positive_number


def _check_plant_arguments(model, dt, initial_state) -> np.ndarray:
    dt = positive_number(dt, "dt")
    check_model(model, dt)
    x0 = model.default_initial_state() if initial_state is None else np.array(initial_state, dtype=float)
    if x0.shape != (model.state_size,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"initial_state: expected {model.state_size} finite numbers, got {initial_state!r}")
    return x0


def _dynamics_size(model: ControlModel) -> int:
    return model.parameter_layout.block("dynamics").size


@TemplateSystem.define("ModelPlant_")
def ModelPlant_(T):
    class Impl(LeafSystem_[T]):
        """The agent's discrete dynamics x[k+1] = x[k] + dt f(x[k], u[k]; p), period dt.

        The input port is named after the model's input (``model.input_port_name``, e.g.
        ``thrusts`` for the quadrotor, ``force`` for the point mass). The dynamics parameters p
        (the model's ``dynamics`` block of theta) are a numeric parameter of the Context, so each
        context has its own; the state is the discrete state. Converts to AutoDiffXd and
        Expression.

        Args:
            model: the agent's control model.
            dt: the period (s).
            initial_state: the default state x[0] (default: the model's).
            dynamics_parameters: the default p (default: the dynamics block of the model's
                ``default_theta()``).
            converter: Drake's scalar converter (used by the scalar conversion, not by callers).

        .. pydrake_system::

            name: ModelPlant
            input_ports:
            - <model.input_port_name>
            output_ports:
            - state
        """

        def _construct(self, model, dt, initial_state=None, dynamics_parameters=None, converter=None):
            LeafSystem_[T].__init__(self, converter)
            x0 = _check_plant_arguments(model, dt, initial_state)
            if dynamics_parameters is None:
                p = model.default_theta()[model.parameter_layout.slices["dynamics"]]
            else:
                p = _checked_parameters(model, dynamics_parameters)
            self.model = model
            self.dt = float(dt)
            self.initial_state = x0
            self.dynamics_parameters = np.array(p, dtype=float)
            self._parameter_index = self.DeclareNumericParameter(BasicVector_[T](self.dynamics_parameters))
            self._state_index = self.DeclareDiscreteState(BasicVector_[T](x0))
            self.DeclareVectorInputPort(model.input_port_name, model.input_size)
            self.DeclareStateOutputPort("state", self._state_index)
            self.DeclarePeriodicDiscreteUpdateEvent(self.dt, 0.0, weak_method(self._step))

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self,
                other.model,
                other.dt,
                other.initial_state,
                other.dynamics_parameters,
                converter=converter,
            )

        def _step(self, context, discrete_state):
            x = context.get_discrete_state(self._state_index).CopyToVector()
            u = self.GetInputPort(self.model.input_port_name).Eval(context)
            p = context.get_numeric_parameter(self._parameter_index).CopyToVector()
            x_next = self.model.euler_step(np.asarray(x), np.asarray(u), np.asarray(p), self.dt)
            discrete_state.get_mutable_vector(self._state_index).SetFromVector(x_next)

        def get_dynamics_parameters(self, context) -> np.ndarray:
            """The dynamics parameters p (the model's ``dynamics`` block) in ``context``."""
            return context.get_numeric_parameter(self._parameter_index).CopyToVector()

        def set_dynamics_parameters(self, context, p) -> None:
            """Sets the dynamics parameters ``p`` (the model's ``dynamics`` block) in ``context``."""
            context.get_mutable_numeric_parameter(self._parameter_index).SetFromVector(
                _checked_parameters(self.model, p)
            )

        def get_state(self, context) -> np.ndarray:
            """The plant's state x in ``context``."""
            return context.get_discrete_state(self._state_index).CopyToVector()

        def set_state(self, context, x) -> None:
            """Sets the plant's state to ``x`` (n numbers) in ``context``."""
            x = np.asarray(x)
            if x.shape != (self.model.state_size,):
                raise ValueError(f"x: expected {self.model.state_size} numbers, got shape {x.shape}")
            if x.dtype != object and not np.all(np.isfinite(x)):
                raise ValueError(f"x: expected finite numbers, got {x.tolist()}")
            context.get_mutable_discrete_state(self._state_index).SetFromVector(x)

    return Impl


ModelPlant = ModelPlant_[None]


def _checked_parameters(model: ControlModel, p) -> np.ndarray:
    p = np.asarray(p)
    size = _dynamics_size(model)
    if p.shape != (size,):
        raise ValueError(
            f"p: expected {size} numbers (the dynamics block of {model.name}), got shape {p.shape}"
        )
    if p.dtype != object and not np.all(np.isfinite(p)):
        raise ValueError(f"p: expected finite numbers, got {p.tolist()}")
    return p


def make_plant(model: ControlModel, dt: float, initial_state=None, dynamics_parameters=None) -> System:
    """The plant of ``model`` at period ``dt``: a :class:`ModelPlant`, or for a model adapted from
    a Drake system, that system discretised by Drake (see ``DrakeSystemModel.make_plant``).

    Its input port is named ``model.input_port_name``, its state output
    :func:`plant_state_port_name`. For a :class:`ModelPlant`, ``initial_state`` and
    ``dynamics_parameters`` are its defaults (None: the model's start state and the dynamics
    block of its default theta). A Drake system's copy keeps that system's own defaults, so for
    such a model both must be None (ValueError otherwise): set a run's start state and
    parameters in its Context with :func:`set_plant_state` and :func:`set_plant_parameters`
    (see :func:`plant_takes_defaults`).
    """
    if plant_takes_defaults(model):
        return ModelPlant(model, dt, initial_state, dynamics_parameters)
    for name, value in (("initial_state", initial_state), ("dynamics_parameters", dynamics_parameters)):
        if value is not None:
            raise ValueError(
                f"{name}: the plant of model {model.name!r} is a copy of its Drake system, which keeps "
                "the system's own defaults; set a run's value in the plant's Context with "
                "oip_drake.systems.set_plant_state / set_plant_parameters"
            )
    return model.make_plant(dt)


def plant_takes_defaults(model: ControlModel) -> bool:
    """Whether :func:`make_plant` takes a start state and dynamics parameters as the plant's
    defaults: True for a :class:`ModelPlant`, False for a model that brings its own plant (a
    model adapted from a Drake system)."""
    return getattr(model, "make_plant", None) is None


def plant_state_port_name(model: ControlModel) -> str:
    """The name of the state output port of ``model``'s plant ("state" unless the model names it)."""
    return getattr(model, "state_port_name", "state")


def set_plant_parameters(model: ControlModel, plant: System, context, p) -> None:
    """Sets the dynamics parameters p (the model's ``dynamics`` block) in the plant's ``context``."""
    setter = getattr(model, "set_plant_parameters", None)
    if setter is not None:
        setter(plant, context, _checked_parameters(model, np.asarray(p, dtype=float)))
    else:
        plant.set_dynamics_parameters(context, np.asarray(p, dtype=float))


def get_plant_parameters(model: ControlModel, plant: System, context) -> np.ndarray:
    """The dynamics parameters p of ``model`` in the ``plant``'s ``context``."""
    getter = getattr(model, "get_plant_parameters", None)
    return getter(plant, context) if getter is not None else plant.get_dynamics_parameters(context)


def set_plant_state(model: ControlModel, plant: System, context, x) -> None:
    """Sets the state of ``model``'s ``plant`` to ``x`` (n numbers) in ``context``."""
    x = np.asarray(x, dtype=float)
    if x.shape != (model.state_size,):
        raise ValueError(f"x: expected {model.state_size} numbers, got shape {x.shape}")
    if isinstance(plant, ModelPlant):
        plant.set_state(context, x)
    else:
        context.SetDiscreteState(x)
