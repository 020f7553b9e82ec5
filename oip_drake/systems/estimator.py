"""The intention estimator as a Drake system: a block users drop into their own diagrams."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from oip_drake import estimator as core
from oip_drake.adaptive_memory import AdaptiveMemory
from oip_drake.estimator import EstimatorState, FilterSettings, ShiftingHorizonEstimator, UpdateReport
from oip_drake.model import ControlModel
from oip_drake.ocp import NewtonOptions
from oip_drake.systems.lifetime import weak_method

#: Entries of the ``status`` output, in order. (Wall-clock timings are not part of the Context;
#: see :class:`UpdateProfile`.)
STATUS_FIELDS = (
    "code", "step", "converged", "solver_iterations", "normalised_innovation", "window_start", "detection",
    "detector_statistic", "goal_inflation", "start_hypotheses", "boost_detection", "start_drift",
)  # fmt: skip
#: The ``start_drift`` entry of the ``status`` output: which Q_xi the update's window shift added
#: (``UpdateReport.start_drift``; 0: the window did not move).
START_DRIFT_CODES = {
    core.START_DRIFT_NONE: 0,
    core.START_DRIFT_SETTINGS: 1,
    core.START_DRIFT_BOOSTED: 2,
    core.START_DRIFT_REDUCED: 3,
}
START_DRIFT_NAMES = {code: name for name, code in START_DRIFT_CODES.items()}
#: The status before the first observation (the ``status`` output until the update at step 0).
STATUS_WAITING = "waiting-for-first-observation"
#: Every ``code`` the ``status`` output can carry.
STATUS_CODES = {
    STATUS_WAITING: -1,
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
    """The estimator system's abstract state: the core state and what the last update produced
    (one value, so that a Context holds all of the estimator's run-time state).

    Args:
        state: the core estimator's state (theta, covariance, observation memory, warm start).
        status: the ``status`` output's entries (:data:`STATUS_FIELDS`).
        predicted_trajectory: (N + 1, n) the last solved prediction; empty before the first update.
        state_estimate: (n,) the filtered estimate of the agent's current state after the last
            successful update; zeros before it.
        state_covariance: (n, n) its covariance; zeros before it.
    """

    state: EstimatorState
    status: np.ndarray
    predicted_trajectory: np.ndarray
    state_estimate: np.ndarray | None = None
    state_covariance: np.ndarray | None = None


def status_vector(report: UpdateReport | None) -> np.ndarray:
    """The ``status`` output (:data:`STATUS_FIELDS`) of an update's ``report``; None gives the
    status before the first observation. A non-finite normalised innovation, detector
    statistic or goal inflation (no innovation computed, a fixed memory, no detection) is
    written as 0."""
    if report is None:
        waiting = {"code": STATUS_CODES[STATUS_WAITING], "step": -1.0, "start_hypotheses": 1.0}
        return np.array([waiting.get(name, 0.0) for name in STATUS_FIELDS], dtype=float)

    def finite(value: float) -> float:
        return value if np.isfinite(value) else 0.0

    return np.array(
        [
            STATUS_CODES[report.status],
            report.step,
            float(report.converged),
            report.solver_iterations,
            finite(report.normalised_innovation),
            report.window_start,
            float(report.detection),
            finite(report.detector_statistic),
            finite(report.goal_inflation),
            report.start_hypotheses,
            float(report.boost_detection),
            START_DRIFT_CODES[report.start_drift],
        ]
    )


@dataclass(frozen=True)
class StatusLog:
    """The per-step columns read from logged ``status`` rows (T, :data:`STATUS_FIELDS`).

    Args:
        names: each step's outcome by name (``initial``, ``updated``, ``skipped-...``).
        solver_iterations: (T,) the Newton iterations of each update's OCP solve.
        start_hypotheses: (T,) the start-state hypotheses run at each update.
        memory: (T,) the memory in use at each update (k - window start; NaN where the step
            made no update).
        detections: the detections of adaptive memory, ``[{"step": k, "statistic": g,
            "inflation": v}, ...]``.
        boost_detections: the steps whose innovation started or extended a start-state drift
            boost (``FilterSettings.start_process_boost``).
        start_drift: each step's ``UpdateReport.start_drift`` (which Q_xi its window shift
            added; "" where the window did not move).
    """

    names: list[str]
    solver_iterations: np.ndarray
    start_hypotheses: np.ndarray
    memory: np.ndarray
    detections: list[dict]
    boost_detections: list[int]
    start_drift: list[str]


def read_status_log(status: np.ndarray) -> StatusLog:
    """The :class:`StatusLog` of logged ``status`` rows (T, :data:`STATUS_FIELDS`), one per step."""

    def column(name: str) -> np.ndarray:
        return status[:, STATUS_FIELDS.index(name)]

    steps = np.arange(status.shape[0])
    codes = column("code")
    updated = codes == STATUS_CODES[core.STATUS_UPDATED]
    statistic, inflation = column("detector_statistic"), column("goal_inflation")
    return StatusLog(
        names=[STATUS_NAMES.get(int(code), "unknown") for code in codes],
        solver_iterations=column("solver_iterations").astype(int),
        start_hypotheses=column("start_hypotheses").astype(int),
        memory=np.where(updated, steps - column("window_start"), np.nan),
        detections=[
            {"step": int(k), "statistic": float(statistic[k]), "inflation": float(inflation[k])}
            for k in np.flatnonzero(column("detection") > 0.5)
        ],
        boost_detections=[int(k) for k in np.flatnonzero(column("boost_detection") > 0.5)],
        start_drift=[START_DRIFT_NAMES.get(int(code), "unknown") for code in column("start_drift")],
    )


#: The parts of an update :class:`UpdateProfile` times, as ``<part>_seconds``.
TIMING_PARTS = ("update", "ocp", "pdp", "filter")


@dataclass
class UpdateProfile:
    """Wall-clock timings of the estimator's updates, kept outside the Context.

    Timings differ from run to run, so they are no part of the State: re-simulating a Context
    gives a bit-identical state history. The estimator adds one record per update, keyed by the
    step, to its ``profile``; :meth:`clear` it before a run (with several contexts simulated at
    once, give each run its own estimator or read the records in between).
    """

    records: dict[int, dict[str, float]] = field(default_factory=dict)

    def clear(self) -> None:
        """Forgets every record (call it before a run)."""
        self.records.clear()

    def add(self, step: int, timings: dict[str, float]) -> None:
        """Records the ``timings`` of the update at ``step`` (an update report's ``timings``:
        "total", "ocp", "pdp", "filter" in seconds) as ``<part>_seconds``."""
        self.records[int(step)] = {
            "update_seconds": timings["total"],
            **{f"{part}_seconds": timings[part] for part in TIMING_PARTS[1:]},
        }

    def series(self, steps: int) -> dict[str, np.ndarray]:
        """Per step k = 0 .. steps - 1, the seconds of each part (NaN where no update ran)."""
        out = {f"{part}_seconds": np.full(steps, np.nan) for part in TIMING_PARTS}
        for step, record in self.records.items():
            if 0 <= step < steps:
                for name, value in record.items():
                    out[name][step] = value
        return out


class IntentionEstimator(LeafSystem):
    """Estimates the goal (and theta) of an observed agent online, once per period dt.

    Wraps :class:`~oip_drake.estimator.ShiftingHorizonEstimator` and takes the same arguments in
    the same order (keyword-only after ``model``): at each sample time k dt it takes
    ``observation`` as the state observed at step k (its measured entries, see ``measurement``)
    and makes one update. All run-time state (theta, covariance, observation memory, warm start,
    last status) is abstract state in the Context, so two contexts never share anything. The
    initial guess theta_0 and its covariance P0 are numeric parameters of the Context
    (:meth:`set_initial_theta`, :meth:`set_initial_covariance`; defaults from the constructor),
    read when the first observation arrives, so one built estimator serves many trials.
    Wall-clock timings go to :attr:`profile` (an :class:`UpdateProfile`), not to the State.

    .. pydrake_system::

        name: IntentionEstimator
        input_ports:
        - observation
        output_ports:
        - goal_estimate
        - parameter_estimate
        - parameter_covariance
        - predicted_trajectory
        - state_estimate
        - state_covariance
        - status

    ``start_state`` chooses where each OCP starts ("estimated", the default: the filter's
    estimate of the agent's state at the window start, estimated jointly with theta; or
    "observed"). ``state_estimate`` (n) is the filtered estimate of the agent's current state and
    ``state_covariance`` (n * n, row by row) its covariance, after the last successful update
    (zeros before it). ``parameter_covariance`` is P of theta flattened row by row (s * s);
    ``predicted_trajectory`` is an
    abstract numpy array (N + 1, n) of the last solved prediction; ``status`` holds
    :data:`STATUS_FIELDS` (``code`` from :data:`STATUS_CODES`; ``normalised_innovation`` is
    e' S^-1 e of the step's innovation, 0 when the step computed none, since no output is NaN;
    ``window_start`` the step the update's window started at, so that step - window_start is the
    memory in use; ``detection`` 1 when adaptive memory detected a goal switch at the update and
    ``detector_statistic`` its change detector's statistic, ``goal_inflation`` the variance the
    detection added to the goal's entries of the covariance; all three 0 with a fixed memory;
    ``start_hypotheses`` the start-state hypotheses run at the update, 1 without a comparison).

    Args:
        model: the agent's control model.
        dt: the sample period (s).
        horizon: T, the agent's final time in steps.
        memory: T_m, None for the full-horizon OCIL baseline, or "adaptive" (or an
            :class:`~oip_drake.adaptive_memory.AdaptiveMemory`): a window that restarts at goal
            switches detected in the innovations.
        initial_theta: the default initial guess theta_0 (a Context parameter).
        filter_settings: covariances and floor; its P0 is the default initial covariance.
        residual_convention: "paper" (default) or "reference-code": which prediction the
            observation is compared with.
        solver_options: settings of the Newton OCP solver (default
            :data:`~oip_drake.estimator.ESTIMATOR_SOLVER_OPTIONS`).
        measurement: the measured state entries (None or "full", "position", "xy" or indices);
            the ``observation`` port has that size.
        innovation_gate: a chi-square threshold above which an update is skipped (None: off).
        start_state: "estimated" (default) or "observed", as above.
    """

    def __init__(
        self,
        model: ControlModel,
        *,
        dt: float,
        horizon: int,
        memory: int | str | AdaptiveMemory | None,
        initial_theta: np.ndarray,
        filter_settings: FilterSettings,
        residual_convention: str = "paper",
        solver_options: NewtonOptions | None = None,
        measurement: str | Sequence[int] | None = None,
        innovation_gate: float | None = None,
        start_state: str = "estimated",
    ):
        LeafSystem.__init__(self)
        self.estimator = ShiftingHorizonEstimator(
            model, dt=dt, horizon=horizon, memory=memory, initial_theta=initial_theta,
            filter_settings=filter_settings, residual_convention=residual_convention,
            solver_options=solver_options, measurement=measurement, innovation_gate=innovation_gate,
            start_state=start_state,
        )  # fmt: skip
        self.model = model
        self.dt = self.estimator.dt
        self.profile = UpdateProfile()
        n, s = model.state_size, model.parameter_size
        default = self.estimator.initial_state()
        initial = EstimatorMemory(
            default, status_vector(None), np.zeros((0, n)), np.zeros(n), np.zeros((n, n))
        )
        self._memory_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        self._theta0_index = self.DeclareNumericParameter(BasicVector(self.estimator.initial_theta))
        self._covariance0_index = self.DeclareNumericParameter(BasicVector(default.covariance.reshape(-1)))
        self.DeclareVectorInputPort("observation", self.estimator.measurement_size)
        ticket = {self.abstract_state_ticket(self._memory_index), self.all_parameters_ticket()}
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
            "state_estimate", n, weak_method(self._calc_state_estimate), prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "state_covariance", n * n, weak_method(self._calc_state_covariance), prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "status", len(STATUS_FIELDS), weak_method(self._calc_status), prerequisites_of_calc=ticket
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.dt, 0.0, weak_method(self._update))

    # --- per-context parameters -------------------------------------------------------------

    def get_initial_theta(self, context) -> np.ndarray:
        """The initial guess theta_0 in ``context``."""
        return context.get_numeric_parameter(self._theta0_index).CopyToVector()

    def set_initial_theta(self, context, theta) -> None:
        """Sets the initial guess theta_0 (``theta``, s finite numbers) in ``context``; it is used
        when the first observation arrives."""
        s = self.model.parameter_size
        theta = np.array(theta, dtype=float).reshape(-1)
        if theta.shape != (s,) or not np.all(np.isfinite(theta)):
            raise ValueError(f"initial_theta: expected {s} finite numbers")
        context.get_mutable_numeric_parameter(self._theta0_index).SetFromVector(theta)

    def get_initial_covariance(self, context) -> np.ndarray:
        """The initial covariance P0 (s x s) in ``context``."""
        s = self.model.parameter_size
        return context.get_numeric_parameter(self._covariance0_index).CopyToVector().reshape(s, s)

    def set_initial_covariance(self, context, covariance) -> None:
        """Sets the initial covariance P0 to ``covariance`` (s x s, symmetric positive
        semi-definite) in ``context``."""
        s = self.model.parameter_size
        matrix = np.array(covariance, dtype=float)
        if matrix.shape != (s, s) or not np.all(np.isfinite(matrix)):
            raise ValueError(f"P0: expected a finite {s}x{s} matrix, got shape {matrix.shape}")
        scale = max(1.0, float(np.abs(matrix).max()))
        if not np.allclose(matrix, matrix.T, rtol=1e-10, atol=1e-14) or (
            np.linalg.eigvalsh(matrix).min() < -1e-12 * scale
        ):
            raise ValueError("P0: expected a symmetric positive semi-definite matrix")
        context.get_mutable_numeric_parameter(self._covariance0_index).SetFromVector(matrix.reshape(-1))

    def initial_state(self, context) -> EstimatorState:
        """The estimator state before any observation, from the parameters in ``context``."""
        initial_theta = self.get_initial_theta(context)
        theta = self.estimator.floored(initial_theta, initial_theta)
        covariance = self.get_initial_covariance(context)
        return replace(
            self.estimator.initial_state(), theta=theta, covariance=covariance, initial_covariance=covariance,
            initial_theta=initial_theta,
        )  # fmt: skip

    # --- state and outputs ------------------------------------------------------------------

    def get_memory(self, context) -> EstimatorMemory:
        """The estimator's run-time state in ``context`` (an :class:`EstimatorMemory`)."""
        return context.get_abstract_state(self._memory_index).get_value()

    def current_state(self, context) -> EstimatorState:
        """The estimator state in ``context`` (before the first update: from its parameters)."""
        state = self.get_memory(context).state
        return self.initial_state(context) if state.step < 0 else state

    def _calc_goal_estimate(self, context, output) -> None:
        theta = self.current_state(context).theta
        output.SetFromVector(theta[self.model.parameter_layout.goal_slice])

    def _calc_parameter_estimate(self, context, output) -> None:
        output.SetFromVector(self.current_state(context).theta)

    def _calc_parameter_covariance(self, context, output) -> None:
        # The theta block: with an estimated start state the filter's covariance also has xi.
        s = self.model.parameter_size
        output.SetFromVector(self.current_state(context).covariance[:s, :s].reshape(-1))

    def _calc_predicted_trajectory(self, context, output) -> None:
        # A copy: the stored array is also the next update's warm start.
        output.set_value(np.array(self.get_memory(context).predicted_trajectory))

    def _calc_state_estimate(self, context, output) -> None:
        output.SetFromVector(self.get_memory(context).state_estimate)

    def _calc_state_covariance(self, context, output) -> None:
        output.SetFromVector(self.get_memory(context).state_covariance.reshape(-1))

    def _calc_status(self, context, output) -> None:
        output.SetFromVector(self.get_memory(context).status)

    def _update(self, context, state):
        memory = self.get_memory(context)
        observation = np.array(self.GetInputPort("observation").Eval(context))
        new_state, report = self.estimator.advance(self.current_state(context), observation)
        self.profile.add(report.step, report.timings)
        predicted = (
            memory.predicted_trajectory if report.predicted_states is None else report.predicted_states
        )
        estimate, covariance = memory.state_estimate, memory.state_covariance
        if report.state_estimate is not None:
            estimate, covariance = report.state_estimate, report.state_covariance
        state.get_mutable_abstract_state(self._memory_index).set_value(
            EstimatorMemory(new_state, status_vector(report), predicted, estimate, covariance)
        )
