"""A :class:`~oip_drake.model.ControlModel` from a user's own Drake system.

:func:`from_drake_system` adapts a Drake ``LeafSystem`` or ``Diagram`` that supports symbolic
scalar conversion (``ToSymbolic``): its dynamics are the system's own time derivatives (a
discrete-time system: its discrete update), evaluated in whatever scalar type the caller uses
(``float``, ``AutoDiffXd``, ``Expression``) on the system converted to that type. Chosen numeric
parameters of the system become the unknown dynamics parameters; the cost is quadratic: a
running cost w_u ||u||^2 and a final cost with one weight per block of state entries,
sum_b w_b ||x_b - target_b||^2, whose targets are the goal where the goal covers them (the goal
may be a subset of the state) and fixed values elsewhere.

A ``MultibodyPlant`` is handled through its manipulator equations, since a symbolic
MultibodyPlant cannot evaluate its time derivatives (drake 1.51) while its mass matrix, bias
term and gravity forces are symbolic: q' = N(q) v, v' = M(q)^-1 (B u + tau_g(q) - C(q, v) v).
(No joint damping or other applied forces enter these equations; the adapter refuses a plant
with joint damping or with force elements other than gravity, and a discrete plant.)

In a simulation diagram the plant is the Drake system itself, discretised by Drake's
``DiscreteTimeApproximation`` with one explicit-Euler step per sample period, so its steps
equal the model's x + dt f(x, u) (to the last bit in the measured cases).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.multibody.tree import ForceElementIndex
from pydrake.symbolic import Expression, MakeVectorVariable, Variable
from pydrake.systems.analysis import DiscreteTimeApproximation, SimulatorConfig
from pydrake.systems.framework import System

from oip_drake.model import ControlModel, ParameterBlock, ParameterLayout
from oip_drake.validation import positive_number


class DrakeSystemError(ValueError):
    """A Drake system that cannot be adapted; the message names the system and the reason."""


@dataclass(frozen=True)
class FinalBlock:
    """One block of the final cost: w ||x[indices] - target||^2 with weight ``weight``."""

    indices: tuple[int, ...]
    weight: float


def _describe(system: System) -> str:
    name = system.get_name() or "(unnamed)"
    return f"{name!r} ({type(system).__name__})"


def _is_multibody_plant(system: System) -> bool:
    return type(system).__name__.startswith("MultibodyPlant")


def _scalar_kind(*arrays) -> type:
    kind = float
    for array in arrays:
        for entry in np.asarray(array, dtype=object).reshape(-1):
            if isinstance(entry, (Expression, Variable)):
                return Expression
            if isinstance(entry, AutoDiffXd):
                kind = AutoDiffXd
    return kind


def _as(kind: type, array) -> np.ndarray:
    array = np.asarray(array, dtype=object).reshape(-1)
    if kind is float:
        return np.array([float(entry) for entry in array])
    return np.array([entry if isinstance(entry, kind) else kind(entry) for entry in array], dtype=object)


def _sized(values, size: int, name: str) -> np.ndarray:
    """``values`` as ``size`` finite floats, else a ValueError naming ``name``."""
    try:
        array = np.array(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {size} numbers, got {values!r}") from None
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected {size} finite numbers, got {values!r}")
    return array


def _determinant(matrix: np.ndarray):
    """Cofactor expansion along the first row (any scalar type; small matrices)."""
    size = matrix.shape[0]
    if size == 1:
        return matrix[0, 0]
    total = 0.0
    for j in range(size):
        minor = np.delete(np.delete(matrix, 0, axis=0), j, axis=1)
        term = matrix[0, j] * _determinant(minor)
        total = total + term if j % 2 == 0 else total - term
    return total


def _solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """matrix^-1 rhs for any scalar type.

    Floats use LAPACK. Drake scalars use the adjugate over one determinant (Cramer's rule), with
    symbolic entries expanded first: one division per entry keeps the second derivatives small
    (for the two-link arm, its Hessians derive 2000 times faster than after Gaussian
    elimination, whose nested quotients grow with every derivative).
    """
    if matrix.dtype != object:
        return np.linalg.solve(matrix, rhs)
    size = matrix.shape[0]
    matrix = np.array(
        [[e.Expand() if isinstance(e, Expression) else e for e in row] for row in matrix], dtype=object
    )
    determinant = _determinant(matrix)
    solution = np.empty(size, dtype=object)
    for i in range(size):
        replaced = matrix.copy()
        replaced[:, i] = rhs
        solution[i] = _determinant(replaced) / determinant
    return solution


class DrakeSystemModel(ControlModel):
    """A ControlModel whose dynamics are a Drake system's (see :func:`from_drake_system`).

    Build it with :func:`from_drake_system`, which fills in the defaults; the arguments are its
    arguments after normalisation.

    Args:
        system: the Drake system (double) whose dynamics are adapted.
        name: the model's name.
        parameters: label -> (numeric parameter group, index) of the unknown dynamics
            parameters, in theta's order.
        final_blocks: label -> :class:`FinalBlock` of the final cost, in theta's order.
        goal_state_indices: the state entries the goal covers (its order).
        position_state_indices: the state entries of the goal's position; a subset of
            ``goal_state_indices``.
        velocity_state_indices: the time derivatives of ``position_state_indices`` in the state
            (may be empty).
        input_weight: the true weight w_u of the running cost w_u ||u||^2.
        final_reference: (n) targets of the final-cost entries the goal does not cover, or None
            for zeros.
        initial_state: (n) the default start state, or None for the system's default context.
        nominal_input: (m) the OCP solver's cold-start input, or None for zeros.
        goal_guess: the estimator's default initial goal guess, or None for the start state's
            goal entries.
        input_port: the name of the agent's input port, or None to find it (the only vector
            input port; ``actuation`` for a MultibodyPlant).
        state_output_port: the name of the state output port, or None to find it (``state`` or
            the only port whose name ends with ``state``).
        position_unit: the unit of the position entries (figure labels).

    Raises :class:`DrakeSystemError` when the system cannot be adapted.
    """

    def __init__(
        self,
        system: System,
        *,
        name: str,
        parameters: Mapping[str, tuple[int, int]],
        final_blocks: Mapping[str, FinalBlock],
        goal_state_indices: Sequence[int],
        position_state_indices: Sequence[int],
        velocity_state_indices: Sequence[int] = (),
        input_weight: float,
        final_reference: Sequence[float] | None,
        initial_state: Sequence[float] | None,
        nominal_input: Sequence[float] | None,
        goal_guess: Sequence[float] | None,
        input_port: str | None,
        state_output_port: str | None,
        position_unit: str = "m",
    ):
        if not isinstance(system, System):
            raise TypeError(f"system: expected a Drake System, got {type(system).__name__}")
        if not (isinstance(name, str) and name):
            raise ValueError(f"name: expected a non-empty string, got {name!r}")
        if not (isinstance(position_unit, str) and position_unit):
            raise ValueError(f"position_unit: expected a non-empty string, got {position_unit!r}")
        self.position_unit = position_unit
        if not final_blocks:
            raise ValueError("final_blocks: expected at least one block (label -> (state indices, weight))")
        # A cost weight <= 0 makes the agent's OCP unbounded or degenerate.
        for label, block in final_blocks.items():
            positive_number(block.weight, f"final_blocks[{label!r}] weight")
        input_weight = positive_number(input_weight, "input_weight")
        labels = [*parameters, "w_u", *final_blocks]
        if len(set(labels)) != len(labels):
            repeated = sorted({label for label in labels if labels.count(label) > 1})
            raise ValueError(
                f"parameters, final_blocks: expected distinct labels (w_u is the input weight's), "
                f"got {repeated} more than once"
            )
        self.name = name
        self._system = system
        self._description = _describe(system)
        self._multibody = _is_multibody_plant(system)
        if not self._multibody and hasattr(system, "GetSystems"):
            plants = [sub.get_name() for sub in system.GetSystems() if _is_multibody_plant(sub)]
            if plants:
                named = "" if "@" in plants[0] else f" {plants[0]!r}"  # "@": Drake's default name
                raise DrakeSystemError(
                    f"from_drake_system: system {self._description} is a Diagram holding a "
                    f"MultibodyPlant{named}; pass the plant itself (the adapter uses its "
                    "manipulator equations, which a diagram does not expose)"
                )
        if self._multibody and not system.is_finalized():
            raise DrakeSystemError(
                f"from_drake_system: system {self._description} is not finalized; call Finalize() first"
            )
        # Conversion first: without it nothing else can be derived, whatever the ports are.
        try:
            symbolic = system.ToSymbolic()
        except Exception as error:
            hint = (
                "; a Python LeafSystem converts when it is written as a TemplateSystem whose "
                "constructor takes a converter (see pydrake.systems.scalar_conversion)"
                if "scalar conversion" in str(error)
                else ""
            )
            raise DrakeSystemError(
                f"from_drake_system: system {self._description} cannot be converted to symbolic "
                f"(ToSymbolic): {error}{hint}"
            ) from None
        if self._multibody:
            self._check_multibody(system)
        context = system.CreateDefaultContext()
        self._input_port = self._find_input(system, input_port)
        self.input_port_name = self._input_port.get_name()
        self.state_port_name = self._find_state_output(system, state_output_port, context)
        self._continuous = context.num_continuous_states() > 0
        if self._continuous == (context.num_discrete_state_groups() > 0) or context.num_abstract_states():
            raise DrakeSystemError(
                f"from_drake_system: system {self._description} needs either continuous state or one "
                "discrete state group (and no abstract state)"
            )
        if not self._continuous:
            attribute = system.GetUniquePeriodicDiscreteUpdateAttribute()
            if attribute is None:
                raise DrakeSystemError(
                    f"from_drake_system: system {self._description} has discrete state but no unique "
                    "periodic discrete update"
                )
            if attribute.offset_sec() != 0.0:
                raise DrakeSystemError(
                    f"from_drake_system: system {self._description} updates at an offset of "
                    f"{attribute.offset_sec():g} s; the estimator samples at 0, dt, 2 dt, ..., so the "
                    "update must have offset 0"
                )
            self.period = attribute.period_sec()
        n = self._state_vector(context).size()
        m = self._input_port.size()
        state_port = system.GetOutputPort(self.state_port_name)
        if not self._outputs_the_state(system, state_port, n):
            raise DrakeSystemError(
                f"from_drake_system: output port {self.state_port_name!r} of system {self._description} "
                f"is not the state: the system has {n} state entries; name its state output port with "
                "state_output_port="
            )
        self.state_names = tuple(f"x{i}" for i in range(n))
        self.input_names = tuple(f"u{i}" for i in range(m))
        self._parameter_entries = tuple(
            self._checked_entry(label, entry, context) for label, entry in parameters.items()
        )
        if len(set(self._parameter_entries)) != len(self._parameter_entries):
            raise DrakeSystemError(
                f"from_drake_system: parameters {dict(parameters)}: two labels name the same numeric "
                "parameter (group, index); each can be estimated once"
            )
        goal_state = tuple(int(i) for i in goal_state_indices)
        self._check_indices(goal_state, n, "goal_state_indices")
        self.goal_state_indices = goal_state
        self.position_state_indices = tuple(int(i) for i in position_state_indices)
        if not set(self.position_state_indices) <= set(goal_state):
            raise ValueError("position_state_indices: expected state entries the goal covers")
        self.goal_position_indices = tuple(goal_state.index(i) for i in self.position_state_indices)
        self.velocity_state_indices = tuple(int(i) for i in velocity_state_indices)
        if self.velocity_state_indices:
            self._check_indices(self.velocity_state_indices, n, "velocity_state_indices")
            if set(self.velocity_state_indices) & set(self.position_state_indices):
                raise ValueError(
                    f"velocity_state_indices: expected entries other than the positions "
                    f"{self.position_state_indices}, got {self.velocity_state_indices}"
                )
            if len(self.velocity_state_indices) != len(self.position_state_indices):
                raise ValueError(
                    f"velocity_state_indices: expected one per position entry "
                    f"({len(self.position_state_indices)}), got {self.velocity_state_indices}"
                )
        self._final_blocks = dict(final_blocks)
        for label, block in self._final_blocks.items():
            self._check_indices(block.indices, n, f"final_blocks[{label!r}]")
        self.final_reference = (
            np.zeros(n) if final_reference is None else _sized(final_reference, n, "final_reference")
        )
        self.parameter_layout = ParameterLayout(
            [
                ParameterBlock("dynamics", tuple(parameters)),
                ParameterBlock("running_weights", ("w_u",)),
                ParameterBlock("final_weights", tuple(self._final_blocks)),
                ParameterBlock("goal", tuple(f"goal_{self.state_names[i]}" for i in goal_state)),
            ]
        )
        self._input_weight = float(input_weight)
        self._initial_state = (
            self._state_vector(context).CopyToVector()
            if initial_state is None
            else _sized(initial_state, n, "initial_state")
        )
        self._nominal_input = (
            np.zeros(m) if nominal_input is None else _sized(nominal_input, m, "nominal_input")
        )
        self._goal_guess = None if goal_guess is None else _sized(goal_guess, len(goal_state), "goal_guess")
        self._by_kind = {float: system, Expression: symbolic, AutoDiffXd: system.ToAutoDiffXd()}
        self._symbolic_key = self._derive_key()

    # --- construction helpers ---------------------------------------------------------------

    def _outputs_the_state(self, system: System, port, n: int) -> bool:
        """Whether ``port`` is a vector port that outputs the state (checked on a context with a
        random state and the input fixed at zero)."""
        if port.get_data_type().name != "kVectorValued" or port.size() != n:
            return False
        context = system.CreateDefaultContext()
        state = np.random.default_rng(0).uniform(1.0, 2.0, n)
        self._state_vector(context).SetFromVector(state)
        for i in range(system.num_input_ports()):
            if system.get_input_port(i).get_data_type().name == "kVectorValued":
                system.get_input_port(i).FixValue(context, np.zeros(system.get_input_port(i).size()))
        try:
            value = np.asarray(port.Eval(context), dtype=float)
        except Exception:  # a port that needs more than the state and a zero input
            return True
        return bool(np.allclose(value, state, rtol=1e-12, atol=0.0))

    def _check_multibody(self, plant) -> None:
        """Refuses what the manipulator equations leave out: a discrete plant, joint damping,
        force elements other than gravity and collision geometry (contact)."""
        if plant.time_step() > 0:
            raise DrakeSystemError(
                f"from_drake_system: system {self._description} is a discrete MultibodyPlant (time_step "
                f"{plant.time_step():g}); build it with time_step=0 (the adapter uses its continuous "
                "manipulator equations)"
            )
        damped = [
            plant.get_joint(index).name()
            for index in plant.GetJointIndices()
            if np.any(np.asarray(plant.get_joint(index).default_damping_vector()) != 0.0)
        ]
        if damped:
            raise DrakeSystemError(
                f"from_drake_system: system {self._description} has joint damping on {damped}, which its "
                "manipulator equations leave out; set the damping to 0"
            )
        collisions = plant.num_collision_geometries()
        if collisions:
            raise DrakeSystemError(
                f"from_drake_system: system {self._description} has collision geometry ({collisions} "
                f"element{'s' if collisions != 1 else ''}); contact forces are not in "
                "its manipulator equations (and the plant the adapter simulates has no SceneGraph): "
                "remove the collision elements (visual geometry is fine)"
            )
        forces = [
            type(plant.get_force_element(ForceElementIndex(i))).__name__
            for i in range(plant.num_force_elements())
        ]
        others = [force for force in forces if force != "UniformGravityFieldElement"]
        if others:
            raise DrakeSystemError(
                f"from_drake_system: system {self._description} has force elements {others}, which its "
                "manipulator equations leave out (only gravity is supported)"
            )

    def _port(self, system: System, name: str, kind: str):
        """The input or output port ``name`` (``kind``: "input" or "output") of ``system``."""
        has, get, count, at = (
            (system.HasInputPort, system.GetInputPort, system.num_input_ports, system.get_input_port)
            if kind == "input"
            else (system.HasOutputPort, system.GetOutputPort, system.num_output_ports, system.get_output_port)
        )
        if not has(name):
            names = [at(i).get_name() for i in range(count())]
            raise DrakeSystemError(
                f"from_drake_system: system {self._description} has no {kind} port {name!r} "
                f"({kind} ports: {names})"
            )
        return get(name)

    def _find_input(self, system: System, name: str | None):
        if name is not None:
            return self._port(system, name, "input")
        vector_ports = [
            system.get_input_port(i)
            for i in range(system.num_input_ports())
            if system.get_input_port(i).get_data_type().name == "kVectorValued"
            and system.get_input_port(i).size() > 0
        ]
        if self._multibody:
            return system.GetInputPort("actuation")
        if len(vector_ports) != 1:
            names = [port.get_name() for port in vector_ports]
            raise DrakeSystemError(
                f"from_drake_system: system {self._description} has vector input ports {names}; "
                "name the agent's input with input_port="
            )
        return vector_ports[0]

    def _find_state_output(self, system: System, name: str | None, context) -> str:
        if name is not None:
            return self._port(system, name, "output").get_name()
        if system.HasOutputPort("state"):
            return "state"
        candidates = [
            system.get_output_port(i).get_name()
            for i in range(system.num_output_ports())
            if system.get_output_port(i).get_name().endswith("state")
        ]
        if len(candidates) != 1:
            names = [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]
            raise DrakeSystemError(
                f"from_drake_system: system {self._description} has output ports {names}, none or "
                "several of them named '...state'; name its state output port with state_output_port="
            )
        return candidates[0]

    def _checked_entry(self, label: str, entry, context) -> tuple[int, int]:
        try:
            group, index = (int(v) for v in entry)
        except (TypeError, ValueError):
            raise DrakeSystemError(
                f"from_drake_system: parameter {label!r} = {entry!r}: expected a pair (numeric parameter "
                "group, index in it)"
            ) from None
        if not 0 <= group < context.num_numeric_parameter_groups() or not (
            0 <= index < context.get_numeric_parameter(group).size()
        ):
            raise DrakeSystemError(
                f"from_drake_system: parameter {label!r} = {entry}: system {self._description} has no "
                "such numeric parameter (group, index)"
            )
        return group, index

    @staticmethod
    def _check_indices(indices, n: int, name: str) -> None:
        if not indices or any(not 0 <= i < n for i in indices) or len(set(indices)) != len(indices):
            raise ValueError(f"{name}: expected distinct state indices in [0, {n}), got {indices}")

    def _state_vector(self, context):
        if context.num_continuous_states():
            return context.get_continuous_state_vector()
        return context.get_discrete_state_vector()

    def _derive_key(self) -> tuple:
        """The dynamics as symbolic text (fixed variable names) plus the cost configuration."""
        x = MakeVectorVariable(self.state_size, "x")
        u = MakeVectorVariable(self.input_size, "u")
        p = MakeVectorVariable(len(self._parameter_entries), "p")
        expressions = [np.array([Expression(v) for v in vs], dtype=object) for vs in (x, u, p)]
        try:
            with np.errstate(invalid="ignore"):
                f = self._evaluate(*expressions)
        except Exception as error:
            raise DrakeSystemError(
                f"from_drake_system: system {self._description} cannot evaluate its dynamics "
                f"symbolically: {error}"
            ) from None
        return (
            tuple(e.to_string() for e in f),
            self._continuous,
            self._parameter_entries,
            tuple((label, block.indices) for label, block in self._final_blocks.items()),
            self.goal_state_indices,
            tuple(self.final_reference),
        )

    def derivatives_cache_key(self) -> tuple:
        """What the compiled derivatives depend on (see :func:`oip_drake.derivatives.model_cache_key`)."""
        return (self.name, self._symbolic_key)

    # --- the dynamics, evaluated by the Drake system ----------------------------------------

    def _evaluate(self, x, u, p) -> np.ndarray:
        kind = _scalar_kind(x, u, p)
        system = self._by_kind[kind]
        x, u, p = _as(kind, x), _as(kind, u), _as(kind, p)
        context = system.CreateDefaultContext()
        for (group, index), value in zip(self._parameter_entries, p, strict=True):
            context.get_mutable_numeric_parameter(group).SetAtIndex(index, value)
        if self._multibody:
            return self._manipulator_equations(system, context, x, u, kind)
        system.get_input_port(self._input_port.get_index()).FixValue(context, u)
        if self._continuous:
            context.SetContinuousState(x)
            return np.asarray(system.EvalTimeDerivatives(context).CopyToVector())
        context.SetDiscreteState(x)
        return np.asarray(system.EvalUniquePeriodicDiscreteUpdate(context).get_vector().CopyToVector())

    def _manipulator_equations(self, plant, context, x, u, kind) -> np.ndarray:
        nq = plant.num_positions()
        plant.SetPositionsAndVelocities(context, x)
        v = x[nq:]
        mass = np.asarray(plant.CalcMassMatrix(context))
        bias = np.asarray(plant.CalcBiasTerm(context))
        gravity = np.asarray(plant.CalcGravityGeneralizedForces(context))
        actuation = np.asarray(self._system.MakeActuationMatrix()).dot(u)
        vdot = _solve(mass, actuation + gravity - bias)
        qdot = np.asarray(plant.MapVelocityToQDot(context, v))
        return np.concatenate([qdot, vdot])

    def continuous_dynamics(self, x, u, p):
        if not self._continuous:
            raise TypeError(f"{self.name}: a discrete-time system has no continuous dynamics")
        return self._evaluate(x, u, p)

    def _check_period(self, dt: float) -> None:
        """ValueError naming ``dt`` unless it is a discrete system's own period."""
        if not self._continuous and abs(dt - self.period) > 1e-12 * max(1.0, self.period):
            raise ValueError(
                f"dt: model {self.name!r} is a discrete-time system that updates every {self.period:g} s, "
                f"not every {dt:g} s"
            )

    def discrete_dynamics(self, x, u, theta, dt: float):
        p = theta[self.parameter_layout.slices["dynamics"]]
        if self._continuous:
            return self.euler_step(x, u, p, dt)
        self._check_period(dt)
        return self._evaluate(x, u, p)

    # --- the cost ---------------------------------------------------------------------------

    def running_features(self, x, u, goal):
        return np.array([u.dot(u)])

    def final_features(self, x, goal):
        features = []
        for block in self._final_blocks.values():
            total = 0.0
            for i in block.indices:
                target = (
                    goal[self.goal_state_indices.index(i)]
                    if i in self.goal_state_indices
                    else (self.final_reference[i])
                )
                error = x[i] - target
                total = total + error * error
            features.append(total)
        return np.array(features)

    # --- defaults ---------------------------------------------------------------------------

    def default_theta(self) -> np.ndarray:
        context = self._system.CreateDefaultContext()
        p = [
            context.get_numeric_parameter(group).GetAtIndex(index) for group, index in self._parameter_entries
        ]
        weights = [block.weight for block in self._final_blocks.values()]
        goal = self._initial_state[list(self.goal_state_indices)]
        return np.concatenate([p, [self._input_weight], weights, goal]).astype(float)

    def default_initial_state(self) -> np.ndarray:
        return self._initial_state.copy()

    def nominal_input(self, theta: np.ndarray) -> np.ndarray:
        return self._nominal_input.copy()

    def default_goal_guess(self) -> np.ndarray:
        if self._goal_guess is not None:
            return self._goal_guess.copy()
        return self.default_initial_state()[list(self.goal_state_indices)]

    # --- the plant in a simulation diagram ----------------------------------------------------

    @property
    def system(self) -> System:
        """The adapted Drake system (double)."""
        return self._system

    def make_plant(self, dt: float) -> System:
        """A copy of the Drake system as a discrete-time plant at period ``dt``.

        A continuous system is wrapped in Drake's ``DiscreteTimeApproximation`` with one
        explicit-Euler step per period (the model's own discretisation); a discrete one is used
        as it is (``dt`` must be its period). The copy's default context keeps the system's own
        defaults: set a run's start state and dynamics parameters in its Context
        (:func:`oip_drake.systems.set_plant_state`, :meth:`set_plant_parameters`;
        :meth:`oip_drake.diagrams.SimulationDiagram.create_context` does both).
        """
        # A copy through scalar conversion keeps the port names (Clone() of a Python system
        # returns a wrapper whose ports are renamed "wrapped_...").
        self._check_period(float(dt))
        system = self._system.ToAutoDiffXd().ToScalarType[float]()
        if not self._continuous:
            return system
        config = SimulatorConfig(
            integration_scheme="explicit_euler", max_step_size=float(dt), use_error_control=False
        )
        return DiscreteTimeApproximation(system, float(dt), config)

    def set_plant_parameters(self, plant: System, context, p) -> None:
        """Sets the dynamics parameters ``p`` (theta's dynamics block, in order) in ``context``.

        Args:
            plant: the plant from :meth:`make_plant` (not needed: the parameters are the
                system's numeric parameters in its context).
            context: the plant's context.
            p: the dynamics parameter values.
        """
        for (group, index), value in zip(self._parameter_entries, p, strict=True):
            context.get_mutable_numeric_parameter(group).SetAtIndex(index, float(value))

    def get_plant_parameters(self, plant: System, context) -> np.ndarray:
        """The dynamics parameters p (theta's dynamics block, in order) in ``context``.

        Args:
            plant: the plant from :meth:`make_plant` (not needed: the parameters are the
                system's numeric parameters in its context).
            context: the plant's context.
        """
        return np.array(
            [
                context.get_numeric_parameter(group).GetAtIndex(index)
                for group, index in self._parameter_entries
            ]
        )


def from_drake_system(
    system: System,
    *,
    name: str,
    goal_state_indices: Sequence[int],
    final_blocks: Mapping[str, tuple[Sequence[int], float]],
    parameters: Mapping[str, tuple[int, int]] | None = None,
    position_state_indices: Sequence[int] | None = None,
    velocity_state_indices: Sequence[int] = (),
    input_weight: float = 0.1,
    final_reference: Sequence[float] | None = None,
    initial_state: Sequence[float] | None = None,
    nominal_input: Sequence[float] | None = None,
    goal_guess: Sequence[float] | None = None,
    input_port: str | None = None,
    state_output_port: str | None = None,
    position_unit: str = "m",
) -> DrakeSystemModel:
    """A :class:`~oip_drake.model.ControlModel` whose dynamics are the Drake ``system``'s.

    Args:
        system: a Drake LeafSystem or Diagram (double) that converts to symbolic: continuous
            state (its time derivatives are f), or one discrete state group with a unique
            periodic update (the update is F; the sample period must equal the scenario's dt),
            or a continuous ``MultibodyPlant`` (manipulator equations, see the module).
        name: the model's name (e.g. the name it is registered under).
        goal_state_indices: the state entries the goal x_g covers (its order).
        final_blocks: label -> (state indices, true weight): the final cost
            sum_b w_b ||x[indices_b] - target||^2, one unknown weight per block; the target of
            an entry is the goal where ``goal_state_indices`` covers it, else ``final_reference``.
        parameters: label -> (numeric parameter group, index in it) of the system's parameters
            that are unknown (theta's dynamics block, in this order); their true values are the
            system's defaults.
        position_state_indices: the state entries of the goal's "position" (err3); default the
            whole goal.
        velocity_state_indices: the time derivatives of ``position_state_indices`` (same order)
            in the state, for the estimator's finite-difference start state; default none.
        input_weight: the true weight w_u of the running cost w_u ||u||^2.
        final_reference: targets (n) of the final-cost entries the goal does not cover (default 0).
        initial_state: the default start state (default: the system's default context).
        nominal_input: the OCP solver's cold-start input (default zeros; e.g. hover thrust).
        goal_guess: the estimator's default initial goal guess (default: the start state's entries).
        input_port: the name of the agent's input port (default: the only vector input port;
            ``actuation`` for a MultibodyPlant).
        state_output_port: the name of the state output port (default ``state`` or the only
            port whose name ends with ``state``).
        position_unit: the unit of the position entries, for figure labels (default "m"; e.g.
            "rad" for joint angles).

    Raises :class:`DrakeSystemError` naming the system and the reason when it cannot be adapted
    (e.g. it does not support ``ToSymbolic``). All derivatives are then derived, once per model,
    with Drake symbolic from the system's own equations by :mod:`oip_drake.derivatives`.
    """
    blocks = {}
    for label, block in dict(final_blocks).items():
        try:
            indices, weight = block
            blocks[label] = FinalBlock(tuple(int(i) for i in indices), weight)
        except (TypeError, ValueError):
            raise ValueError(
                f"final_blocks[{label!r}]: expected (state indices, weight), got {block!r}"
            ) from None
    return DrakeSystemModel(
        system,
        name=name,
        parameters=dict(parameters or {}),
        final_blocks=blocks,
        goal_state_indices=goal_state_indices,
        position_state_indices=goal_state_indices
        if position_state_indices is None
        else position_state_indices,
        velocity_state_indices=velocity_state_indices,
        input_weight=input_weight,
        final_reference=final_reference,
        initial_state=initial_state,
        nominal_input=nominal_input,
        goal_guess=goal_guess,
        input_port=input_port,
        state_output_port=state_output_port,
        position_unit=position_unit,
    )
