"""Discrete-time plants built from a :class:`~oip_drake.model.ControlModel`'s own dynamics code."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from oip_drake.model import ControlModel
from oip_drake.models.quadrotor import Quadrotor
from oip_drake.systems.lifetime import weak_method


def _check_plant_arguments(model, dt, initial_state) -> np.ndarray:
    if not isinstance(model, ControlModel):
        raise TypeError(f"model: expected a ControlModel, got {type(model).__name__}")
    if not (isinstance(dt, (int, float)) and not isinstance(dt, bool) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: expected a positive number, got {dt!r}")
    x0 = model.default_initial_state() if initial_state is None else np.array(initial_state, dtype=float)
    if x0.shape != (model.state_size,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"initial_state: expected {model.state_size} finite numbers, got {initial_state!r}")
    return x0


@TemplateSystem.define("ModelPlant_")
def ModelPlant_(T):
    class Impl(LeafSystem_[T]):
        """The agent's discrete dynamics x[k+1] = x[k] + dt f(x[k], u[k]; p), period dt.

        The dynamics parameters p are a numeric parameter of the Context, so each context can
        have its own (e.g. mass); the state is the discrete state. Converts to AutoDiffXd and
        Expression.

        .. pydrake_system::

            name: ModelPlant
            input_ports:
            - <input_port_name> (model.input_size)
            output_ports:
            - state (model.state_size)
        """

        def _construct(self, model, dt, initial_state=None, input_port_name="input", converter=None):
            LeafSystem_[T].__init__(self, converter)
            x0 = _check_plant_arguments(model, dt, initial_state)
            self.model = model
            self.dt = float(dt)
            self.initial_state = x0
            self.input_port_name = input_port_name
            p = model.default_theta()[model.parameter_layout.slices["dynamics"]]
            self._parameter_index = self.DeclareNumericParameter(BasicVector_[T](p))
            self._state_index = self.DeclareDiscreteState(BasicVector_[T](x0))
            self.DeclareVectorInputPort(input_port_name, model.input_size)
            self.DeclareStateOutputPort("state", self._state_index)
            self.DeclarePeriodicDiscreteUpdateEvent(self.dt, 0.0, weak_method(self._step))

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, other.model, other.dt, other.initial_state, other.input_port_name, converter=converter
            )

        def _step(self, context, discrete_state):
            x = context.get_discrete_state(self._state_index).CopyToVector()
            u = self.get_input_port(0).Eval(context)
            p = context.get_numeric_parameter(self._parameter_index).CopyToVector()
            x_next = self.model.euler_step(np.asarray(x), np.asarray(u), np.asarray(p), self.dt)
            discrete_state.get_mutable_vector(self._state_index).SetFromVector(x_next)

        def get_dynamics_parameters(self, context) -> np.ndarray:
            """The dynamics parameters p (the model's ``dynamics`` block) in ``context``."""
            return context.get_numeric_parameter(self._parameter_index).CopyToVector()

        def set_dynamics_parameters(self, context, p) -> None:
            p = np.asarray(p)
            size = self.model.parameter_layout.block("dynamics").size
            if p.shape != (size,):
                raise ValueError(f"p: expected {size} numbers, got shape {p.shape}")
            context.get_mutable_numeric_parameter(self._parameter_index).SetFromVector(p)

        def set_state(self, context, x) -> None:
            x = np.asarray(x)
            if x.shape != (self.model.state_size,):
                raise ValueError(f"x: expected {self.model.state_size} numbers, got shape {x.shape}")
            context.get_mutable_discrete_state(self._state_index).SetFromVector(x)

    return Impl


ModelPlant = ModelPlant_[None]


@TemplateSystem.define("QuadrotorPlant_")
def QuadrotorPlant_(T):
    class Impl(ModelPlant_[T]):
        """The quadrotor of DESIGN section 4 as a discrete-time Drake plant.

        .. pydrake_system::

            name: QuadrotorPlant
            input_ports:
            - thrusts (4)
            output_ports:
            - state (13)

        Parameters in the Context: [Jx, Jy, Jz, mass, l, c]. State [r, v, q, w].
        """

        def _construct(self, dt=0.15, initial_state=None, model=None, converter=None):
            model = Quadrotor() if model is None else model
            ModelPlant_[T]._construct(self, model, dt, initial_state, "thrusts", converter=converter)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.dt, other.initial_state, other.model, converter=converter)

        def get_mass(self, context):
            return self.get_dynamics_parameters(context)[3]

        def set_mass(self, context, mass) -> None:
            p = self.get_dynamics_parameters(context)
            p[3] = mass
            self.set_dynamics_parameters(context, p)

    return Impl


QuadrotorPlant = QuadrotorPlant_[None]
