"""The intention estimator as a Drake system: a block users drop into their own diagrams."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from oip_drake import estimator as core
from oip_drake.estimator import EstimatorState, FilterSettings, ShiftingHorizonEstimator, UpdateReport
from oip_drake.model import ControlModel
from oip_drake.ocp import NewtonOptions
from oip_drake.systems.lifetime import weak_method

#: Entries of the ``status`` output, in order.
STATUS_FIELDS = (
    "code", "step", "converged", "solver_iterations",
    "update_seconds", "ocp_seconds", "pdp_seconds", "filter_seconds", "normalised_innovation",
)  # fmt: skip
#: The ``code`` entry of ``status``: -1 before the first observation, then one of these.
STATUS_CODES = {
    core.STATUS_INITIAL: 0,
    core.STATUS_UPDATED: 1,
    core.STATUS_SKIPPED_OBSERVATION: 3,
    core.STATUS_SKIPPED_SOLVER: 4,
    core.STATUS_SKIPPED_UPDATE: 5,
    core.STATUS_HORIZON_ENDED: 6,
    core.STATUS_SKIPPED_GATE: 7,
}
STATUS_NAMES = {code: name for name, code in STATUS_CODES.items()}


@dataclass(frozen=True)
class EstimatorMemory:
    """The estimator system's abstract state: the core state and what the last update produced."""

    state: EstimatorState
    status: np.ndarray  # STATUS_FIELDS
    predicted_trajectory: np.ndarray  # (N + 1, n), empty before the first update


def status_vector(report: UpdateReport | None) -> np.ndarray:
    if report is None:
        return np.array([-1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    timings = report.timings
    return np.array(
        [
            STATUS_CODES[report.status],
            report.step,
            float(report.converged),
            report.solver_iterations,
            timings["total"],
            timings["ocp"],
            timings["pdp"],
            timings["filter"],
            report.normalised_innovation if np.isfinite(report.normalised_innovation) else 0.0,
        ]
    )


class IntentionEstimator(LeafSystem):
    """Estimates the goal (and theta) of an observed agent online, once per period dt.

    Wraps :class:`~oip_drake.estimator.ShiftingHorizonEstimator`: at each sample time k dt it
    takes ``observation`` as the state observed at step k (its measured entries, see
    ``measurement``) and makes one update. All run-time state (theta, covariance, observation
    memory, warm start, last status) is abstract state in the Context, so two contexts never
    share anything.

    .. pydrake_system::

        name: IntentionEstimator
        input_ports:
        - observation
        output_ports:
        - goal_estimate
        - parameter_estimate
        - parameter_covariance
        - predicted_trajectory
        - status

    ``parameter_covariance`` is P flattened row by row (s * s); ``predicted_trajectory`` is an
    abstract numpy array (N + 1, n) of the last solved prediction; ``status`` holds
    :data:`STATUS_FIELDS` (``code`` from :data:`STATUS_CODES`; ``normalised_innovation`` is
    e' S^-1 e of the step's innovation, 0 when the step computed none, since no output is NaN).
    """

    def __init__(
        self,
        model: ControlModel,
        dt: float,
        horizon: int,
        memory: int | None,
        filter_settings: FilterSettings,
        initial_theta: np.ndarray,
        residual_convention: str = "paper",
        solver_options: NewtonOptions | None = None,
        measurement: str | Sequence[int] | None = None,
        innovation_gate: float | None = None,
    ):
        LeafSystem.__init__(self)
        self.estimator = ShiftingHorizonEstimator(
            model, dt, horizon, memory, initial_theta, filter_settings, residual_convention, solver_options,
            measurement, innovation_gate,
        )  # fmt: skip
        self.model = model
        self.dt = self.estimator.dt
        n, s = model.state_size, model.parameter_size
        initial = EstimatorMemory(self.estimator.initial_state(), status_vector(None), np.zeros((0, n)))
        self._memory_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        self.DeclareVectorInputPort("observation", self.estimator.measurement_size)
        ticket = {self.abstract_state_ticket(self._memory_index)}
        self.DeclareVectorOutputPort(
            "goal_estimate",
            model.goal_size,
            weak_method(self._calc_goal_estimate),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "parameter_estimate", s, weak_method(self._calc_parameter_estimate), prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "parameter_covariance", s * s, weak_method(self._calc_parameter_covariance),
            prerequisites_of_calc=ticket,
        )  # fmt: skip
        self.DeclareAbstractOutputPort(
            "predicted_trajectory",
            lambda: AbstractValue.Make(np.zeros((0, n))),
            weak_method(self._calc_predicted_trajectory),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "status", len(STATUS_FIELDS), weak_method(self._calc_status), prerequisites_of_calc=ticket
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.dt, 0.0, weak_method(self._update))

    def get_memory(self, context) -> EstimatorMemory:
        return context.get_abstract_state(self._memory_index).get_value()

    def _calc_goal_estimate(self, context, output) -> None:
        theta = self.get_memory(context).state.theta
        output.SetFromVector(theta[self.model.parameter_layout.goal_slice])

    def _calc_parameter_estimate(self, context, output) -> None:
        output.SetFromVector(self.get_memory(context).state.theta)

    def _calc_parameter_covariance(self, context, output) -> None:
        # The theta block: with an estimated start state the filter's covariance also has xi.
        s = self.model.parameter_size
        output.SetFromVector(self.get_memory(context).state.covariance[:s, :s].reshape(-1))

    def _calc_predicted_trajectory(self, context, output) -> None:
        output.set_value(self.get_memory(context).predicted_trajectory)

    def _calc_status(self, context, output) -> None:
        output.SetFromVector(self.get_memory(context).status)

    def _update(self, context, state):
        memory = self.get_memory(context)
        observation = np.array(self.get_input_port(0).Eval(context))
        new_state, report = self.estimator.advance(memory.state, observation)
        predicted = (
            memory.predicted_trajectory if report.predicted_states is None else report.predicted_states
        )
        state.get_mutable_abstract_state(self._memory_index).set_value(
            EstimatorMemory(new_state, status_vector(report), predicted)
        )
