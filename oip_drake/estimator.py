"""The shifting-horizon intention estimator (the paper's Algorithm 1), free of any framework.

At each step t >= 1 the estimator re-solves the agent's OCP with theta_{t-1} from the state
observed at the window start, differentiates the predicted state at t with PDP and corrects theta
with one EKF update. ``memory=None`` keeps the window start at 0: the OCIL full-horizon baseline.

The estimator may observe only part of the state (``measurement``: the measured state indices);
the filter then uses C = S dx/dtheta. The OCP's start state is the observation at the window
start; entries that are not measured there (or not finite) are filled, in this order: velocities
whose positions are measured by finite differences of those positions
(``ControlModel.velocity_state_indices``), then from the latest prediction of that state, from
the first later observation in the window that has them, and from the model's default initial
state.

The estimator object holds only configuration. Everything that changes from step to step lives in
an :class:`EstimatorState`, so that a Drake system can keep it in its Context; :meth:`advance`
is a pure function of (state, observation). :meth:`update` is a convenience for scripts.
"""

from __future__ import annotations

import numbers
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from oip_drake.adaptive_memory import AdaptiveMemory, DetectorState, detect, matched_inflation, window_start
from oip_drake.ekf import FilterUpdate, apply_floor, kalman_update
from oip_drake.measurement import measurement_indices, on_measured_entries
from oip_drake.model import ControlModel, check_model
from oip_drake.ocp import NewtonOCPSolver, NewtonOptions, OCPSolution
from oip_drake.pdp import PDPError, SolutionPass, predicted_solution, solution_sensitivity
from oip_drake.start_boost import BoostState, StartProcessBoost, boosted, observe_innovation, smooth
from oip_drake.validation import (
    finite_vector,
    float_vector,
    is_count,
    is_real,
    positive_number,
    positive_numbers,
)

RESIDUAL_CONVENTIONS = ("paper", "reference-code")
#: Where each OCP starts: "estimated", the filter's estimate of the agent's state at the window
#: start (estimated jointly with theta), or "observed", the observation there (the paper's
#: Algorithm 1 as printed; the reference-code convention always uses it).
START_STATES = ("estimated", "observed")

#: The estimator's Newton settings. Warm-started solves converge in 1-4 iterations on clean data
#: and in up to about 40 under noise, so a warm solve still unconverged after 40 is counted as
#: failed (and retried, see ShiftingHorizonEstimator._retried_solve). Cold solves (the first one,
#: and the retries) may take 300. Cold solves keep the solver's defaults: the straight line to
#: the goal as the state guess (the start state held over the horizon is the retry's guess) and
#: the short-step rule with its ceiling. Against the held start state without the short-step
#: rule (the previous setting), on the noise study (100 trials per setting): skipped updates at
#: normal 0.5 / uniform 1.0 0.41 / 0.19 % against 0.53 / 0.71 % (OCIL), the other levels'
#: results unchanged; on 30 of its trials, run back to back (before the ceiling and reset were
#: added), 41.3 s against 58.6 s.
#: (Before the retries of a failed solve existed, and without the ceiling, the line guess with
#: the short-step rule had skipped more: OCIL at uniform 1.0 8.97 % against 4.48 %.)
ESTIMATOR_SOLVER_OPTIONS = NewtonOptions(max_iterations=300, warm_max_iterations=40)

#: The last retry of a failed solve follows the path from the last solution's (theta, start
#: state) to the update's in this many steps; a step that fails is halved, at most
#: CONTINUATION_HALVINGS times along the whole path (at most 35 warm solves).
CONTINUATION_STEPS = 4
CONTINUATION_HALVINGS = 3

#: The retries of a failed solve, in their order (ShiftingHorizonEstimator._retried_solve). The
#: studies record it with each trial, so that a resumed study runs again what other rules made.
FAILED_SOLVE_RETRIES = {
    "order": ["cold", "other-state-guess", "continuation"],
    "continuation_steps": CONTINUATION_STEPS,
    "continuation_halvings": CONTINUATION_HALVINGS,
}

#: The relative floor of the paper convention (FilterSettings.relative_floor None): a mass, an
#: inertia, a coefficient or a weight stays at or above 3 % of its initial guess. Measured with
#: +-25 % guesses, OCIL (full horizon), where the filter drove an inertia or the torque
#: coefficient to the absolute floor 1e-8 and the solves then failed:
#: - the timing study (R2 schedule, 100 trials): skipped updates 203 (in 27 trials) -> 0, updates
#:   over 150 ms 0.54 % -> 0, median final err13 2.92 -> 2.70 (0.001, 0.01 and 0.05 also skipped
#:   none on 18 of its trials);
#: - the 20-seed R3 stress run: runs with skipped updates 2 -> 1, median final err13 10.2 -> 5.69.
#:   0.01 left 4 runs skipping (a floor can itself make solves fail), 0.1 1 run (median 7.1),
#:   0.2 none but 6 runs above err13 10. 3 % was chosen on these runs.
DEFAULT_RELATIVE_FLOOR = 0.03


def resolved_relative_floor(relative_floor: float | None, residual_convention: str) -> float:
    """The relative floor in use: ``relative_floor``, or for None the default of
    ``residual_convention`` (:data:`DEFAULT_RELATIVE_FLOOR` for "paper", 0 for "reference-code")."""
    if relative_floor is not None:
        return float(relative_floor)
    return DEFAULT_RELATIVE_FLOOR if residual_convention == "paper" else 0.0


#: The goal's random walk of a shifting window with an estimated start state in the paper
#: convention (FilterSettings.goal_random_walk None): 1e-4 per update is added to Q on the
#: goal's position entries, so that the goal's variance never collapses and the goal, not the
#: start state, takes the innovations of an agent that switched goals. Measured (100 trials,
#: T_m = 10) against the constant goal:
#: - after each switch of two-switches and switch-interval 20 / 30 at noise 0 the mean err13
#:   over 10 steps fell to 0.55-0.75x the observed start state's (the constant goal: up to
#:   1.51x), the final err13 by 22-52x; with normal noise 0.05 the after-switch means stayed,
#:   the finals fell to 0.64-0.83x;
#: - R2 at noise 0 ends at 4.3e-6 instead of 0.0032, R4 at 1.6e-4 instead of 0.0106;
#: - 1e-3 was better after the switches (5 trials) but ended 2.1x worse at normal 0.2 (OCIL).
#: The full horizon (OCIL) keeps a constant goal: with the walk, one of the 20 seeds of the R3
#: stress run skipped 25 updates (none without it) and OCIL at normal 0.2 ended 1.16x worse (8
#: trials). So do the observed start state (Algorithm 1 as printed) and the reference-code
#: convention (Q as given).
DEFAULT_GOAL_RANDOM_WALK = 1e-4


def resolved_goal_random_walk(
    goal_random_walk: float | None,
    model: ControlModel,
    memory,
    horizon: int,
    residual_convention: str,
    start_state: str,
) -> float:
    """The goal's random walk in use: ``goal_random_walk``, or for None
    :data:`DEFAULT_GOAL_RANDOM_WALK` where the window of ``memory`` moves in a run of
    ``horizon`` steps (:func:`window_shifts`), the start state is estimated (``start_state``
    "estimated" and ``residual_convention`` "paper") and ``model`` has goal position entries,
    else 0."""
    if goal_random_walk is not None:
        return float(goal_random_walk)
    walks = (
        estimates_start_state(start_state, residual_convention)
        and window_shifts(memory, horizon)
        and bool(model.goal_position_indices)
    )
    return DEFAULT_GOAL_RANDOM_WALK if walks else 0.0


def estimates_start_state(start_state: str, residual_convention: str) -> bool:
    """Whether a run with ``start_state`` and ``residual_convention`` estimates each window's
    start state: "estimated" in the paper convention (the reference-code convention always
    starts at the observation)."""
    return start_state == "estimated" and residual_convention == "paper"


def window_shifts(memory, horizon: int) -> bool:
    """Whether the window of ``memory`` (T_m, None for the full horizon, or adaptive memory:
    ``"adaptive"`` or an :class:`AdaptiveMemory`) moves during a run of ``horizon`` steps."""
    if memory == "adaptive" or isinstance(memory, AdaptiveMemory):
        return True
    return memory is not None and memory < horizon - 1


#: Status strings reported by each update.
STATUS_INITIAL = "initial"
STATUS_UPDATED = "updated"
STATUS_SKIPPED_OBSERVATION = "skipped-non-finite-observation"
STATUS_SKIPPED_SOLVER = "skipped-solver-failure"
STATUS_SKIPPED_UPDATE = "skipped-invalid-update"
STATUS_SKIPPED_GATE = "skipped-innovation-gate"
STATUS_HORIZON_ENDED = "skipped-horizon-ended"

#: Which Q_xi a window shift added (``UpdateReport.start_drift``): the settings', the boosted
#: one, or the one reduced while the innovations are smooth (:mod:`oip_drake.start_boost`).
START_DRIFT_SETTINGS = "settings"
START_DRIFT_BOOSTED = "boosted"
START_DRIFT_REDUCED = "reduced"
#: ``UpdateReport.start_drift`` of an update whose window did not move (or without a start
#: state to move).
START_DRIFT_NONE = ""

#: A start-state hypothesis whose log-likelihood falls this far below the best one's (a
#: likelihood ratio of e^20, 5e8) is dropped before the comparison ends. Measured on the 400
#: noise-study trials at normal 0.5 and uniform 1.0: every trial record the same as without the
#: rule, in 0.55-0.63x the trial time (a wrong attitude's solves take many Newton iterations).
HYPOTHESIS_LOG_LIKELIHOOD_MARGIN = 20.0


@dataclass(frozen=True)
class FilterSettings:
    """Covariances and the floor of the parameter filter (full matrices).

    Args:
        initial_covariance: P0 (s x s), the prior covariance of theta.
        measurement_covariance: R (measurement size, square), the observation noise.
        process_covariance: Q (s x s) added to theta's covariance at each step (an update or a
            skipped one: theta is a random walk); None means 0.
        floor: the lower bound kept on the non-goal entries of theta (masses, inertias, weights).
        relative_floor: a second lower bound on each non-goal entry, this fraction of the size of
            its initial guess: the filter may move a mass, an inertia or a weight to
            ``relative_floor`` times its guess, not further. None: :data:`DEFAULT_RELATIVE_FLOOR`
            (0.03) with the paper residual convention, 0 with the reference-code convention (the
            authors' code has only the absolute floor). Why: an inertia or a torque coefficient
            that the filter drives to the absolute floor (1e-8) makes the OCP so stiff that no
            solver converges, and every later update is skipped (OCIL with +-25 % guesses).
        unmeasured_start_variance: with an estimated start state, the prior variance of xi's
            entries that the observation does not measure (filled by the fill rules): one
            number for every such entry, or one per state entry (n; the measured ones' are
            not used). None: the model's (:meth:`ControlModel.unmeasured_start_variance`: 1,
            the quadrotors 0.01 on their attitude and body rates). Resolved to the n-vector
            when the estimator is built.
        start_noise_covariance: the noise covariance of the observation as a measurement of the
            agent's state (measured entries, square): xi's prior, the default Q_xi and the
            re-anchoring use it. None: R. Close to 0, the estimated start state reduces to the
            observed one.
        start_process_covariance: Q_xi (n x n), added to xi's covariance at each window shift so
            that the start state can follow an agent that re-planned. None: the start noise on
            the measured entries, 0 on the others; a random walk on entries no observation
            corrects would only soak up the innovations (measured on a replay measuring x, y
            only: Q_xi = R I ended 2.78 m from the goal, R on x, y only 0.045 m). The default is
            resolved when the estimator is built, so a ``replace`` of ``start_noise_covariance``
            on an estimator's validated settings keeps its resolved Q_xi.
        reanchor_inflation: at each window shift, the observation at the new window start is
            also fused into xi (xi only: theta is held), with the start noise multiplied by this
            factor (a second use of that observation, hence the inflation); None: xi is only
            propagated along the solution.
        start_hypothesis_steps: with an estimated start state, the number of steps (from the
            first update of a run) over which the model's other start-state hypotheses
            (:meth:`ControlModel.start_state_hypotheses`, e.g. the quadrotor turned half a turn
            when its observed quaternion is very noisy) run beside the observed one; then the
            one whose innovations had the highest likelihood is kept. 0 turns them off. Why:
            with normal noise 0.5 on a quadrotor's quaternion, 9 of the 41 full-horizon trials
            whose first observation was over 90 degrees off the true attitude diverged from it
            (err3 above 1000).
        start_process_boost: with an estimated start state, a
            :class:`~oip_drake.start_boost.StartProcessBoost`: after an abrupt change of the
            innovations (an agent that changed course) the window shifts of the next few steps
            add a larger Q_xi (a multiple of the start noise) instead of
            ``start_process_covariance``, and while the innovations are smooth (a model error,
            not noise) a smaller one, so that Q_xi can be small while the goal holds. None
            (the default): Q_xi is always ``start_process_covariance``.
        goal_random_walk: a variance per update added to Q on the goal's position entries (a
            random walk of the goal, with which the estimate follows a goal switch); 0: none.
            None (the default): :data:`DEFAULT_GOAL_RANDOM_WALK` with a shifting window and an
            estimated start state in the paper convention, else 0 (the full horizon, the
            observed start state and the reference-code convention keep a constant goal);
            resolved when the estimator is built (as the relative floor).
            :meth:`from_scalars` with ``Q_goal_position`` sets Q there instead and this to 0.
    """

    initial_covariance: np.ndarray
    measurement_covariance: np.ndarray
    process_covariance: np.ndarray | None = None
    floor: float = 1e-8
    unmeasured_start_variance: float | np.ndarray | None = None
    start_noise_covariance: np.ndarray | None = None
    start_process_covariance: np.ndarray | None = None
    reanchor_inflation: float | None = 2.0
    relative_floor: float | None = None
    start_hypothesis_steps: int = 10
    start_process_boost: StartProcessBoost | None = None
    goal_random_walk: float | None = None

    @classmethod
    def from_scalars(
        cls,
        model: ControlModel,
        P0: float = 1e-7,
        P0_goal_position: float | None = 1e-4,
        R: float = 1e-7,
        Q: float = 0.0,
        floor: float = 1e-8,
        measurement_size: int | None = None,
        Q_start: float | None = None,
        relative_floor: float | None = None,
        Q_goal_position: float | None = None,
    ) -> FilterSettings:
        """P0 = P0 I with ``P0_goal_position`` on the goal's position entries, R = R I, Q = Q I
        with ``Q_goal_position`` on the goal's position entries (a random walk of the goal, with
        which the estimate follows a goal switch; it replaces the default walk, see
        ``goal_random_walk``). None (the default): Q there too, plus the default walk where it
        applies.

        ``model`` gives the sizes and the goal's position entries; ``floor`` is the lower bound
        of the non-goal entries and ``relative_floor`` the fraction of their initial guesses
        below which they are not moved either (see the class). R has ``measurement_size`` rows
        (default: the state size, a full-state measurement). ``Q_start`` sets Q_xi = Q_start I
        on every state entry, measured or not, for an estimated start state (default: None, the
        start noise, i.e. R, on the measured entries only; a scenario file's ``filter.Q_start``
        and :meth:`from_noise` act on the measured entries only). Measured on R2 and R4: Q_xi
        = 0 leaves the start state on the old plan after a switch (final err13 0.51 and 7.1 at
        noise 0), Q_xi = R ends at 0.0032 and 0.011 (both without the goal's random walk).
        """
        check_model(model)
        P0 = positive_number(P0, "P0", allow_zero=True)
        if P0_goal_position is not None:
            P0_goal_position = positive_number(P0_goal_position, "P0_goal_position", allow_zero=True)
        R = positive_number(R, "R")
        Q = positive_number(Q, "Q", allow_zero=True)
        if Q_goal_position is not None:
            Q_goal_position = positive_number(Q_goal_position, "Q_goal_position", allow_zero=True)
        floor = positive_number(floor, "floor", allow_zero=True)
        if Q_start is not None:
            Q_start = positive_number(Q_start, "Q_start", allow_zero=True)
        if measurement_size is not None and not is_count(measurement_size):
            raise ValueError(f"measurement_size: expected an integer >= 1, got {measurement_size!r}")
        s = model.parameter_size
        n = model.state_size if measurement_size is None else int(measurement_size)
        goal_positions = model.goal_position_parameter_indices
        diagonal, process = np.full(s, P0), np.full(s, Q)
        if P0_goal_position is not None:
            diagonal[goal_positions] = P0_goal_position
        if Q_goal_position is not None:
            process[goal_positions] = Q_goal_position
        return cls(
            initial_covariance=np.diag(diagonal),
            measurement_covariance=R * np.eye(n),
            process_covariance=np.diag(process) if process.any() else None,
            floor=floor,
            start_process_covariance=None if Q_start is None else Q_start * np.eye(model.state_size),
            relative_floor=relative_floor,
            goal_random_walk=None if Q_goal_position is None else 0.0,
        )

    @classmethod
    def from_noise(
        cls,
        model: ControlModel,
        sigma: float | Sequence[float],
        measurement: str | Sequence[int] | None = None,
        P0: float = 1e-4,
        P0_goal_position: float | None = 10.0,
        Q: float = 0.0,
        floor: float = 1e-8,
        relative_floor: float | None = None,
        start_process_scale: float = 1.0,
        Q_goal_position: float | None = None,
    ) -> FilterSettings:
        """Settings from the noise standard deviation of each measured entry: R = diag(sigma^2).

        ``model`` gives the sizes; ``P0_goal_position`` is the prior variance of the goal's
        position entries, ``floor`` and ``relative_floor`` the lower bounds of the non-goal
        entries (see the class), ``Q_goal_position`` Q on the goal's position entries (as in
        :meth:`from_scalars`).

        ``sigma`` is one number or one per measured entry (``measurement`` as for the
        estimator). Defaults: P0 = 1e-4 on the dynamics parameters and weights (they are roughly
        known), 10 on the goal's position entries (a goal within a few metres), Q = 0 (plus the
        goal's default random walk, see the class), Q_xi = ``start_process_scale`` R on the
        measured entries (the start state may drift by a measurement's noise per window shift,
        which lets the window follow an agent that re-planned). For a goal that does not switch,
        0.1 is better: on the noise study's fixed-goal trials the shifting horizon's median final
        goal position error was 0.51-0.67x the default's at every noisy level, with about as
        many trials ending above 1 m^2 (a few more swung far off on the way); 0.01 moved the goal
        sooner but let many more trials swing far off at strong noise. (Measured with a
        constant goal, before the goal's random walk was the default.)
        """
        check_model(model)
        indices = measurement_indices(model, measurement)
        size = len(indices)
        sigmas = _noise_levels(sigma, size)
        start_process_scale = positive_number(start_process_scale, "start_process_scale", allow_zero=True)
        settings = cls.from_scalars(
            model, P0, P0_goal_position, 1.0, Q, floor, measurement_size=size, relative_floor=relative_floor,
            Q_goal_position=Q_goal_position,
        )  # fmt: skip
        settings = replace(settings, measurement_covariance=np.diag(sigmas**2))
        if start_process_scale != 1.0:
            start_process = on_measured_entries(
                start_process_scale * np.diag(sigmas**2), indices, model.state_size
            )
            settings = replace(settings, start_process_covariance=start_process)
        return settings


def _noise_levels(sigma, size: int) -> np.ndarray:
    """``sigma`` (one positive number, or one per measured entry) as ``size`` numbers; else
    ValueError naming it."""
    return positive_numbers(sigma, size, "sigma", "measured entry")


@dataclass
class WarmStart:
    """What the next solve starts from: the last solution and its Riccati pass.

    The next solve's initial guess is this solution shifted to the new window start and moved
    to first order in the theta correction and the new start state (the PDP predictor, one
    closed-loop rollout of the deviations); the multiple-shooting solver takes it as it is.

    Args:
        window_start: the absolute step of the solution's first state.
        states: (N + 1, n) the solution's states.
        controls: (N, m) its inputs.
        costates: (N + 1, n) its costates.
        riccati: gains and parameter columns at the solution, with its theta.
    """

    window_start: int
    states: np.ndarray
    controls: np.ndarray
    costates: np.ndarray
    riccati: SolutionPass

    @property
    def policy_states(self) -> np.ndarray:
        """The predicted states at absolute times window_start .. T - 1."""
        return self.states[:-1]


@dataclass
class EstimatorState:
    """Everything that changes between updates (kept in a Drake Context by the LeafSystem).

    Args:
        step: the index of the last observation received; -1 before the first.
        theta: the current estimate of theta.
        covariance: its covariance; with an estimated start state the joint covariance of
            [theta; xi].
        observations: (T + 1, measurement size), rows 0 .. step filled.
        warm_start: what the next solve starts from, or None (a cold start).
        start_estimate: with an estimated start state, xi, the estimate of the agent's state at
            the window start ``start_window``.
        start_window: the window start that ``start_estimate`` belongs to (-1: none yet).
        failed_solves: updates skipped for a failed solve since the last successful one.
        detector: with adaptive memory, the change detector's state (None otherwise).
        initial_covariance: P0 of this run (theta's prior covariance), whose shape adaptive
            memory's inflation takes; None: the filter settings' P0.
        failed_problem: the inputs (solver options, dt, horizon, theta, start state and
            initial guess) of the last solve that did not converge; while updates keep failing,
            a solve with exactly these inputs is not made again (it would fail the same way).
            None after a successful update.
        initial_theta: the initial guess of this run, to which the relative floor refers; None:
            the estimator's ``initial_theta``.
        log_likelihood: while start-state hypotheses are compared, the log-likelihood of this
            hypothesis's innovations so far (the sum of log N(e; 0, S) over the updates made);
            0 otherwise.
        rivals: the other start-state hypotheses still compared with this one (states of their
            own); empty once the comparison has ended, or when there is none.
        hypothesis_steps: the steps made while the hypotheses were compared.
        start_anchor: after start-state hypotheses were compared, the start state the kept one
            was anchored at (the observed one, filled, or a hypothesis); a failed solve in the
            same window re-anchors xi there, so a hypothesis once kept is not replaced by the
            observation. None otherwise.
        anchor_window: the window start ``start_anchor`` belongs to (-1: none).
        boost: with ``FilterSettings.start_process_boost``, its detector's state (None
            otherwise).
    """

    step: int
    theta: np.ndarray
    covariance: np.ndarray
    observations: np.ndarray
    warm_start: WarmStart | None = None
    start_estimate: np.ndarray | None = None
    start_window: int = -1
    failed_solves: int = 0
    detector: DetectorState | None = None
    initial_covariance: np.ndarray | None = None
    failed_problem: tuple | None = None
    initial_theta: np.ndarray | None = None
    log_likelihood: float = 0.0
    rivals: tuple[EstimatorState, ...] = ()
    hypothesis_steps: int = 0
    start_anchor: np.ndarray | None = None
    anchor_window: int = -1
    boost: BoostState | None = None


@dataclass
class UpdateReport:
    """What one call of :meth:`ShiftingHorizonEstimator.advance` did.

    Args:
        step: the step of the observation.
        status: the outcome (one of the ``STATUS_*`` strings).
        theta: theta after the step (held when the update was skipped).
        covariance: theta's covariance after the step (s x s).
        goal: the goal entries of ``theta``.
        window_start: the window's first step.
        prediction_index: the observation's index within the window (step - window_start).
        predicted_states: (N + 1, n) the solution's states, absolute times window_start .. T.
        innovation: the observation minus the prediction (measured entries).
        normalised_innovation: e' S^-1 e of the innovation (what the chi-square gate compares),
            when computed; after a detection made again in the new window, that pass's.
        solver_iterations: Newton iterations of the step's solves.
        converged: whether the solve converged.
        state_estimate: the filtered estimate of the agent's state now (x_hat_t corrected by
            this update).
        state_covariance: its covariance.
        start_state: the state at the window start: with the observed start state, the one the
            OCP started from; with the estimated one, xi after this update's correction (the
            OCP started from xi before it, ``predicted_states[0]``).
        detection: with adaptive memory, whether this update detected a goal switch: the window
            restarts at the estimated switch time, by default already for this update (made
            again there; its other fields are then the second pass's).
        detector_statistic: with adaptive memory, the detector's statistic at this update (before
            the reset that follows a detection); NaN otherwise.
        goal_inflation: at a detection, the variance v added to the goal's inflated entries
            (times P0's shape; :attr:`AdaptiveMemory.goal_variance`); NaN otherwise.
        start_hypotheses: the start-state hypotheses run at this update (1 without a
            comparison); the other fields are those of the most likely one, ``timings`` and
            ``solver_iterations`` the sums over all of them.
        start_drift: with an estimated start state, which Q_xi this update's window shift added
            (``FilterSettings.start_process_boost``): ``"settings"`` (``start_process_covariance``),
            ``"boosted"`` (during a boost) or ``"reduced"`` (smooth innovations, with a
            ``smooth_scale`` below 1); ``""`` when the window did not move.
        boost_detection: whether this update's innovation started (or extended) a boost.
        timings: wall time (s) of the OCP solve, PDP, the filter and the whole step.
    """

    step: int
    status: str
    theta: np.ndarray
    covariance: np.ndarray
    goal: np.ndarray
    window_start: int = 0
    prediction_index: int = 0
    predicted_states: np.ndarray | None = None
    innovation: np.ndarray | None = None
    normalised_innovation: float = float("nan")
    solver_iterations: int = 0
    converged: bool = True
    state_estimate: np.ndarray | None = None
    state_covariance: np.ndarray | None = None
    start_state: np.ndarray | None = None
    detection: bool = False
    detector_statistic: float = float("nan")
    goal_inflation: float = float("nan")
    start_hypotheses: int = 1
    start_drift: str = START_DRIFT_NONE
    boost_detection: bool = False
    timings: dict[str, float] = field(default_factory=lambda: dict(ocp=0.0, pdp=0.0, filter=0.0, total=0.0))

    @property
    def start_boosted(self) -> bool:
        """Whether this update's window shift added the boosted Q_xi."""
        return self.start_drift == START_DRIFT_BOOSTED

    @property
    def skipped(self) -> bool:
        """Whether this step made no update (skipped, or the initial step)."""
        return self.status.startswith("skipped") or self.status == STATUS_INITIAL


class ShiftingHorizonEstimator:
    """Online estimator of theta (and so of the goal) from observations of the agent's state.

    Every argument after ``model`` is keyword-only (the same as
    :class:`~oip_drake.systems.IntentionEstimator`'s, in the same order).

    Args:
        model: the agent's control model.
        dt: the sample period (s).
        horizon: T, the agent's final time in steps.
        memory: T_m, None for the full-horizon OCIL baseline (T_m >= horizon - 1 is the same:
            the window never moves), or "adaptive" (or an
            :class:`~oip_drake.adaptive_memory.AdaptiveMemory` with its settings): the window
            grows while the goal holds and restarts at a switch that a change detector finds
            in the innovations (paper convention only).
        initial_theta: the initial guess of theta.
        filter_settings: covariances and floor.
        residual_convention: "paper" (default; the residual of the observation at t against the
            prediction from the window start) or "reference-code" (the authors' code's
            convention, for reproducing its numbers; it always uses the observed start state).
        solver_options: settings of the Newton OCP solver (default
            :data:`ESTIMATOR_SOLVER_OPTIONS`).
        measurement: the measured state entries: None or "full" (default), "position", "xy",
            or a sequence of state indices (see :func:`oip_drake.measurement.measurement_indices`).
            Observations and R have that size.
        innovation_gate: a chi-square gate, off by default (None). An update whose normalised
            innovation e' S^-1 e exceeds this threshold is skipped (status
            ``skipped-innovation-gate``), the estimate and covariance are held and the
            observation is not used as a start state later. With exact models and R the
            statistic is chi-square with as many degrees of freedom as measured entries; in
            practice the noise of the window's start state inflates it, so calibrate the
            threshold on data (e.g. a multiple of the largest value of a clean run).
        start_state: where each window's OCP starts: "estimated" (default; xi estimated jointly
            with theta) or "observed" (the observation at the window start, the fill rules for
            unmeasured entries).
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
        dt = positive_number(dt, "dt")
        check_model(model, dt)
        if solver_options is not None and not isinstance(solver_options, NewtonOptions):
            raise TypeError(f"solver_options: expected NewtonOptions, got {type(solver_options).__name__}")
        if not (isinstance(horizon, (int, np.integer)) and not isinstance(horizon, bool) and horizon >= 2):
            raise ValueError(f"horizon: expected an integer >= 2, got {horizon!r}")
        memory = _validated_memory(memory)
        if residual_convention not in RESIDUAL_CONVENTIONS:
            raise ValueError(
                f"residual_convention: expected one of {RESIDUAL_CONVENTIONS}, got {residual_convention!r}"
            )
        if isinstance(memory, AdaptiveMemory) and residual_convention != "paper":
            raise ValueError(
                f"memory: adaptive memory needs residual_convention 'paper', got {residual_convention!r}"
            )
        if (
            isinstance(memory, AdaptiveMemory)
            and memory.inflated_entries == "goal-position"
            and not model.goal_position_indices
        ):
            raise ValueError(
                f"memory: adaptive memory inflates the goal's position entries, and model {model.name!r} "
                "has none (no position_state_indices); use AdaptiveMemory(inflated_entries='goal')"
            )
        self.model = model
        self.dt = float(dt)
        self.horizon = int(horizon)
        #: T_m (an int), None (OCIL) or the :class:`AdaptiveMemory` settings.
        self.memory = memory
        self.residual_convention = residual_convention
        if start_state not in START_STATES:
            raise ValueError(f"start_state: expected one of {START_STATES}, got {start_state!r}")
        self.start_state = start_state
        self.measurement = measurement_indices(model, measurement)
        if innovation_gate is not None and not (
            isinstance(innovation_gate, numbers.Real)
            and not isinstance(innovation_gate, bool)
            and np.isfinite(innovation_gate)
            and innovation_gate > 0
        ):
            raise ValueError(f"innovation_gate: expected a positive number or None, got {innovation_gate!r}")
        self.innovation_gate = None if innovation_gate is None else float(innovation_gate)
        s = model.parameter_size
        self.initial_theta = finite_vector(initial_theta, s, "initial_theta")
        settings = _validated_filter(
            filter_settings, s, self.measurement_size, model.state_size, list(self.measurement),
            model_unmeasured_variance=model.unmeasured_start_variance(),
        )  # fmt: skip
        settings = replace(
            settings,
            relative_floor=resolved_relative_floor(settings.relative_floor, residual_convention),
            goal_random_walk=resolved_goal_random_walk(
                settings.goal_random_walk, model, memory, horizon, residual_convention, start_state
            ),
        )
        if settings.goal_random_walk and not model.goal_position_indices:
            raise ValueError(
                f"goal_random_walk: model {model.name!r} has no goal position entries "
                "(goal_position_indices) for a random walk; give 0 or None"
            )
        #: The validated filter settings, their relative floor and goal random walk resolved for
        #: the convention and start state (so reusing them for another estimator carries these
        #: values over).
        self.filter_settings = settings
        #: Q in use: the settings' process covariance plus the goal's random walk (None: 0).
        self.process_covariance = _with_goal_walk(
            settings.process_covariance, settings.goal_random_walk, model.goal_position_parameter_indices, s
        )
        self.solver = NewtonOCPSolver(model, self.dt, solver_options or ESTIMATOR_SOLVER_OPTIONS)
        other_guess = "hold" if self.solver.options.cold_state_guess == "line" else "line"
        #: The solver of the retry from the other cold state guess: the start state held over
        #: the horizon where the options say "line" (the default), else the line to the goal;
        #: None for models whose goal is not of the state's size, where the solver's "line" is
        #: "hold".
        self._other_guess_solver = None
        if model.goal_size == model.state_size:
            self._other_guess_solver = NewtonOCPSolver(
                model, self.dt, replace(self.solver.options, cold_state_guess=other_guess)
            )
        self._detector_threshold = (
            memory.resolved_threshold(self.measurement_size) if isinstance(memory, AdaptiveMemory) else None
        )
        self._non_goal = model.parameter_layout.non_goal_mask
        # The boost acts on the window shifts of an estimated start state only (none with the
        # full horizon, whose window never moves).
        boost = self.filter_settings.start_process_boost
        self._boost = boost if self.estimates_start_state and window_shifts(memory, self.horizon) else None
        self._boosted_start_process = self._smooth_start_process = None
        if self._boost is not None:
            drift = self.filter_settings.start_process_covariance
            if boost.smooth_scale is not None and boost.smooth_scale < 1.0:  # 1 reduces nothing
                self._smooth_start_process = boost.smooth_scale * drift
            self._boosted_start_process = boost.scale * on_measured_entries(
                self.filter_settings.start_noise_covariance, self.measurement, model.state_size
            )
            excess = self._boosted_start_process - drift
            if np.linalg.eigvalsh(0.5 * (excess + excess.T)).min() < -1e-12 * np.abs(excess).max():
                raise ValueError(
                    "start_process_boost.scale: the boosted drift (scale times the start noise, on the "
                    "measured entries) is below start_process_covariance somewhere; a boost must raise "
                    "Q_xi: raise the scale or lower Q_xi"
                )
        self.state = self.initial_state()

    @property
    def measurement_size(self) -> int:
        """The number of entries of each observation."""
        return len(self.measurement)

    # --- the functional core ----------------------------------------------------------------

    def initial_state(self) -> EstimatorState:
        """The state before any observation."""
        return EstimatorState(
            step=-1,
            theta=self.floored(self.initial_theta, self.initial_theta),
            covariance=self.filter_settings.initial_covariance.copy(),
            observations=np.full((self.horizon + 1, self.measurement_size), np.nan),
            detector=DetectorState() if self.adaptive else None,
            initial_covariance=self.filter_settings.initial_covariance.copy(),
            initial_theta=self.initial_theta.copy(),
            boost=BoostState() if self._boost is not None else None,
        )

    def floored(self, theta: np.ndarray, initial_theta: np.ndarray) -> np.ndarray:
        """A copy of ``theta`` whose non-goal entries are kept at or above both floors: the
        absolute one and the relative floor times the size of their ``initial_theta`` entry."""
        settings = self.filter_settings
        mask = self._non_goal
        lower = np.maximum(settings.floor, settings.relative_floor * np.abs(initial_theta[mask]))
        return apply_floor(theta, mask, lower)

    @property
    def adaptive(self) -> bool:
        """Whether the memory is adaptive."""
        return isinstance(self.memory, AdaptiveMemory)

    @property
    def detector_threshold(self) -> float | None:
        """With adaptive memory, the detector's threshold in use (calibrated or given)."""
        return self._detector_threshold

    def window(self, step: int, state: EstimatorState | None = None) -> tuple[int, int]:
        """(window start, prediction index within the window) for the update at ``step`` >= 1;
        with adaptive memory the window depends on the detector in ``state`` (default: the
        estimator's own state)."""
        memory = self.memory
        if self.adaptive:
            detector = (self.state if state is None else state).detector
            start = window_start(memory, detector, step)
            return start, step - start
        if self.residual_convention == "paper":
            start = 0 if memory is None else max(step - memory, 0)
            return start, step - start
        if memory is None or step <= memory:
            return 0, step
        return step - 1 - memory, memory

    def advance(self, state: EstimatorState, observation: np.ndarray) -> tuple[EstimatorState, UpdateReport]:
        """Takes the observation of the next step; returns the new state and a report."""
        observation = self._checked_observation(observation)
        members = (
            (replace(state, rivals=()), *state.rivals)
            if state.rivals
            else self._start_hypotheses(state, observation)
        )
        if not members:
            return self._advance(state, observation, detecting=True)
        return self._compared(members, observation)

    def _checked_observation(self, observation) -> np.ndarray:
        """``observation`` as a 1-D float array of the measurement's size (NaN and inf allowed:
        a missing entry), else ValueError naming it."""
        return float_vector(observation, self.measurement_size, "observation")

    def _start_hypotheses(self, state: EstimatorState, observation: np.ndarray) -> tuple[EstimatorState, ...]:
        """At the first anchoring of xi in a run (the first update with an estimated start
        state): ``state`` anchored at the observed start state and at each of the model's other
        hypotheses, when the model offers any (:meth:`ControlModel.start_state_hypotheses`);
        else none."""
        if state.start_estimate is not None or not self.estimates_start_state:
            return ()  # not the first anchoring of the run (every later update returns here)
        step = state.step + 1
        observation = np.asarray(observation, dtype=float).reshape(-1)
        if not (
            self.filter_settings.start_hypothesis_steps > 0
            and 1 <= step < self.horizon
            and observation.shape == (self.measurement_size,)
            and np.all(np.isfinite(observation))
        ):
            return ()
        window_start, _ = self.window(step, state)
        observations = state.observations.copy()
        observations[step] = observation
        observed = self.observed_start_state(state, observations, window_start, step)
        measured = np.zeros(self.model.state_size, dtype=bool)
        measured[list(self.measurement)] = True
        alternatives = self.model.start_state_hypotheses(observed, self._start_prior(), measured)
        if not alternatives:
            return ()
        return tuple(
            self._anchored(state, observations, window_start, step, start=start)
            for start in (observed, *alternatives)
        )

    def _compared(
        self, members: tuple[EstimatorState, ...], observation: np.ndarray
    ) -> tuple[EstimatorState, UpdateReport]:
        """One step of every start-state hypothesis in ``members`` (the first the reported one):
        the most likely one is reported and carries the others as rivals for
        ``start_hypothesis_steps`` steps. A hypothesis whose update was skipped while another's
        was made is dropped, and so is one :data:`HYPOTHESIS_LOG_LIKELIHOOD_MARGIN` below the
        best; when no update was made (a non-finite observation, the gate) all are kept but
        those whose solve failed, and when every solve failed the comparison ends with the first
        member."""
        results = [self._advance(member, observation, detecting=True, comparing=True) for member in members]
        considered = results
        if all(result[1].status == STATUS_SKIPPED_SOLVER for result in results):
            # Every solve failed: the comparison ends with the hypothesis reported so far (each
            # would be re-anchored, in a window that moved at the observation: copies of one).
            considered = results[:1]
        kept = (
            [result for result in considered if result[1].status == STATUS_UPDATED]
            or [result for result in considered if result[1].status != STATUS_SKIPPED_SOLVER]
            or considered
        )
        # max keeps the first of equals: the hypothesis reported so far, when no update was made.
        best_state, report = max(kept, key=lambda result: result[0].log_likelihood)
        least = best_state.log_likelihood - HYPOTHESIS_LOG_LIKELIHOOD_MARGIN
        rivals = tuple(
            result[0] for result in kept if result[0] is not best_state and result[0].log_likelihood >= least
        )
        steps = members[0].hypothesis_steps + 1
        if steps >= self.filter_settings.start_hypothesis_steps or not rivals:
            new_state = replace(best_state, rivals=(), hypothesis_steps=0, log_likelihood=0.0)
        else:
            new_state = replace(best_state, rivals=rivals, hypothesis_steps=steps)
        report.start_hypotheses = len(members)
        report.solver_iterations = sum(result[1].solver_iterations for result in results)
        report.timings = {part: sum(result[1].timings[part] for result in results) for part in report.timings}
        return new_state, report

    def _advance(
        self, state: EstimatorState, observation: np.ndarray, detecting: bool, comparing: bool = False
    ) -> tuple[EstimatorState, UpdateReport]:
        """:meth:`advance`; without ``detecting`` the change detector does not see this update
        (the second pass of an update that detected a switch); with ``comparing`` the update's
        log-likelihood is added to the state's (start-state hypotheses)."""
        started = time.perf_counter()
        observation = self._checked_observation(observation)
        step = state.step + 1
        observations = state.observations.copy() if step <= self.horizon else state.observations
        if step <= self.horizon:
            observations[step] = observation
        new_state = replace(state, step=step, observations=observations)

        timings = dict(ocp=0.0, pdp=0.0, filter=0.0, total=0.0)

        process = self.process_covariance
        drift = {"added": False}  # whether a skipped step's Q is in new_state's covariance

        def drifted(covariance: np.ndarray) -> np.ndarray:
            """``covariance`` plus Q on theta's entries: theta is a random walk, so a step
            without an update still lets it drift (before a window shift, as an update does)."""
            drift["added"] = True
            covariance = covariance.copy()
            covariance[: process.shape[0], : process.shape[0]] += process
            return covariance

        def finish(status: str, **details) -> tuple[EstimatorState, UpdateReport]:
            """Reports ``new_state`` (theta and P held unless updated); ``details`` are report fields."""
            skipped = status.startswith("skipped") and 1 <= step < self.horizon
            if process is not None and skipped and not drift["added"]:
                new_state.covariance = drifted(new_state.covariance)
            if status == STATUS_SKIPPED_SOLVER:
                new_state.failed_solves = state.failed_solves + 1
                # Rule: a failed solve re-anchors the start state next time (at the observations, or at
                # a start-state hypothesis kept for the window); else (a fixed window, as OCIL's) the
                # same failing problem would return.
                new_state.start_window = -1
            report = self._report(step, status, new_state)
            for name, value in details.items():
                setattr(report, name, value)
            report.timings = {**timings, "total": time.perf_counter() - started}
            return new_state, report

        missing = not np.all(np.isfinite(observation))
        if missing and (step == 0 or step >= self.horizon):
            return finish(STATUS_SKIPPED_OBSERVATION)
        if step == 0:
            return finish(STATUS_INITIAL)
        if step >= self.horizon:
            return finish(STATUS_HORIZON_ENDED)
        window_start, index = self.window(step, state)
        estimated = self.estimates_start_state
        if missing and not (
            estimated
            and state.start_estimate is not None
            and state.start_window == window_start
            and step + 1 < self.horizon
            and self.window(step + 1, state)[0] != window_start
        ):
            return finish(STATUS_SKIPPED_OBSERVATION, window_start=window_start, prediction_index=index)
        # From here on a missing observation (its window moves at the next step) only solves
        # the OCP, to move xi along the solution (see _held_start); if that solve fails, the
        # step is a failed solve (skipped-solver-failure), and xi is re-anchored next time.
        if estimated and (state.start_estimate is None or state.start_window != window_start):
            # The first window, or a window the last update could not move the estimate to (a
            # failed solve): (re-)anchor the start state at the observations, or at the start
            # this window was anchored at before (a start-state hypothesis once kept).
            anchor = state.start_anchor if state.anchor_window == window_start else None
            state = self._anchored(state, observations, window_start, step, start=anchor)
            new_state = replace(new_state, covariance=state.covariance, start_estimate=state.start_estimate,
                                start_window=window_start, start_anchor=state.start_anchor,
                                anchor_window=state.anchor_window)  # fmt: skip
        if estimated:
            start_state = state.start_estimate
        else:
            start_state = self.observed_start_state(state, observations, window_start, step)
        # The Q_xi of this update's window shift, by the boost's state before this update.
        start_process, start_drift = self._start_process(state, step)
        theta = state.theta
        s = self.model.parameter_size

        tic = time.perf_counter()
        guess_states, guess_controls, guess_costates = self._warm_guess(state, window_start, start_state)
        horizon = self.horizon - window_start
        problem = (
            self.solver.options, self.dt, horizon, theta, start_state, guess_states, guess_controls,
            guess_costates,
        )  # fmt: skip
        if state.failed_solves > 0 and _same_problem(problem, state.failed_problem):
            # Rule: the solver is deterministic, so a solve that failed to converge fails
            # again from the same inputs, and with a failure before this update it is not
            # retried (OCIL after a failure: its window, theta and start state do not
            # move); the update is skipped without solving, as it would be.
            timings["ocp"] = time.perf_counter() - tic
            return finish(
                STATUS_SKIPPED_SOLVER, window_start=window_start, prediction_index=index, converged=False
            )
        try:
            solution = self.solver.solve(
                theta, start_state, horizon, initial_controls=guess_controls, initial_states=guess_states,
                initial_costates=guess_costates, parameter_sensitivity=True,
            )  # fmt: skip
            iterations = solution.iterations
            if not solution.converged:
                # Later updates without a retry (below) would fail the same way from these inputs.
                new_state.failed_problem = tuple(
                    part.copy() if isinstance(part, np.ndarray) else part for part in problem
                )
            if not solution.converged and state.failed_solves == 0:
                # Rule: the first failed solve after a successful update (or the first solve)
                # is retried in the same update (see _retried_solve). Later failures in a row
                # are not retried, which bounds their cost.
                retried, retry_iterations = self._retried_solve(
                    state, guess_states is not None, window_start, theta, start_state, horizon
                )
                iterations += retry_iterations
                if retried is not None:
                    solution = retried
        except np.linalg.LinAlgError:
            return finish(STATUS_SKIPPED_SOLVER, converged=False)
        timings["ocp"] = time.perf_counter() - tic
        solved = dict(
            window_start=window_start,
            prediction_index=index,
            converged=solution.converged,
            solver_iterations=iterations,
        )
        # Rule: a prediction from a solve that did not converge is not trusted; the update is
        # skipped and the estimate and covariance are held (the next step tries again).
        if not solution.converged or not (
            np.all(np.isfinite(solution.states)) and np.all(np.isfinite(solution.controls))
        ):
            return finish(STATUS_SKIPPED_SOLVER, **solved)

        tic = time.perf_counter()
        # The next window start is never past this step (with adaptive memory it is known only
        # after the detector has seen this update), so the rows up to ``index`` cover the shift.
        try:
            sensitivity = solution_sensitivity(
                self.solver.derivatives, solution, theta, stop_index=index, initial_state=estimated
            )
        except PDPError:
            return finish(STATUS_SKIPPED_SOLVER, **solved)
        timings["pdp"] = time.perf_counter() - tic

        def held(
            status: str, detector=state.detector, added_variance=None
        ) -> tuple[EstimatorState, UpdateReport]:
            """A skipped update: theta held, xi moved to the next window start (_held_start);
            ``added_variance``: a detection's goal inflation, applied after the move (as after
            an update)."""
            covariance = state.covariance if process is None else drifted(state.covariance)
            if not self._held_start(
                new_state, solution, sensitivity, window_start, step, detector, covariance, start_process
            ):
                new_state.covariance = covariance  # xi did not move: P with the step's Q, unmoved
            else:
                solved["start_drift"] = start_drift
                if added_variance is not None:
                    new_state.covariance = self._inflated_goal(new_state.covariance, state, added_variance)
            return finish(status, **solved)

        if missing:
            return held(STATUS_SKIPPED_OBSERVATION)

        tic = time.perf_counter()
        measured = list(self.measurement)
        innovation = observation - solution.states[index][measured]
        settings = self.filter_settings
        # The filter's vector: theta, and with an estimated start state also xi (the agent's
        # state at the window start); the prediction's derivative is [X_i, Phi_i].
        derivative = sensitivity.state[index]
        vector = theta
        process = self.process_covariance
        if estimated:
            derivative = np.concatenate([derivative, sensitivity.initial_state[index]], axis=1)
            vector = np.concatenate([theta, start_state])
            if process is not None:
                process = _block_diagonal(process, np.zeros((self.model.state_size,) * 2))
        try:
            update = kalman_update(
                vector, state.covariance, derivative[measured], innovation, settings.measurement_covariance,
                process,
            )  # fmt: skip
        except np.linalg.LinAlgError:
            return held(STATUS_SKIPPED_UPDATE)
        solved["normalised_innovation"] = update.normalised_innovation
        timings["filter"] = time.perf_counter() - tic
        detector, detected = state.detector, False
        if self.adaptive and detecting:
            # The detector sees every innovation, also one the gate rejects (a switch's are large).
            detector, detected = detect(
                self.memory, state.detector, step, update.normalised_innovation, self.measurement_size,
                self._detector_threshold, window_start,
            )  # fmt: skip
            new_state.detector = detector
            solved["detection"] = detected
            solved["detector_statistic"] = detector.detections[-1][1] if detected else detector.statistic
            if detected:
                added_variance = self._inflation_variance(
                    state, derivative[measured], innovation, process, update.normalised_innovation
                )
                solved["goal_inflation"] = added_variance
                # Until an update is made with it, the held covariance carries the inflation.
                new_state.covariance = self._inflated_goal(state.covariance, state, added_variance)
                restart = replace(state, detector=detector, covariance=new_state.covariance)
            if (
                detected
                and self.memory.update_in_new_window
                and self.window(step, restart)[0] != window_start
            ):
                # Rule: the update is made again in the restarted window, with the inflated
                # covariance, so that the goal moves at the detection already (the first pass
                # served the detector). If that update is not made, this one stands.
                second_state, report = self._advance(
                    restart, observation, detecting=False, comparing=comparing
                )
                if report.status == STATUS_UPDATED:
                    report.detection = True
                    report.detector_statistic = solved["detector_statistic"]
                    report.goal_inflation = added_variance
                    report.solver_iterations += iterations
                    report.timings = {
                        part: report.timings[part] + timings[part] for part in ("ocp", "pdp", "filter")
                    } | {"total": time.perf_counter() - started}
                    return second_state, report
        if self._boost is not None and state.boost is not None:
            # Like adaptive memory's detector, the boost's sees every innovation, also a gated one.
            new_state.boost, solved["boost_detection"] = observe_innovation(
                self._boost, state.boost, step, innovation
            )
        if self.innovation_gate is not None and not update.normalised_innovation <= self.innovation_gate:
            # A rejected observation is also no start state for later windows.
            new_state.observations[step] = np.nan
            return held(STATUS_SKIPPED_GATE, detector, added_variance if detected else None)
        initial_theta = self.initial_theta if state.initial_theta is None else state.initial_theta
        new_theta = self.floored(update.theta[:s], initial_theta)
        if not (_is_finite(new_theta) and _is_finite(update.covariance) and _is_psd(update.covariance)):
            return held(STATUS_SKIPPED_UPDATE, detector, added_variance if detected else None)

        covariance = update.covariance
        next_start = window_start
        if step + 1 < self.horizon:
            next_start = self.window(step + 1, replace(state, detector=detector))[0]
        shift = next_start - window_start
        reported_start = start_state
        if estimated:
            new_start, covariance = self._normalised_start(update.theta[s:], covariance)
            updated_covariance = covariance
            reported_start = new_start
            change = np.concatenate([new_theta - theta, new_start - start_state])
            state_estimate = solution.states[index] + derivative @ change
            if shift:
                solved["start_drift"] = start_drift
                new_start, covariance = self._shifted_start(
                    solution, sensitivity, shift, change, covariance, new_theta, observations[next_start],
                    start_process,
                )  # fmt: skip
            new_state.start_estimate = new_start
            new_state.start_window = next_start
        else:
            updated_covariance = covariance
            state_estimate = solution.states[index] + derivative @ (new_theta - theta)
        state_covariance = derivative @ updated_covariance @ derivative.T
        if detected:
            # The window restarts at the next update, with the detection's goal inflation.
            covariance = self._inflated_goal(covariance, state, added_variance)

        new_state.theta = new_theta
        new_state.covariance = covariance
        new_state.detector = detector
        if comparing:
            new_state.log_likelihood = state.log_likelihood + _log_likelihood(update)
        new_state.failed_solves = 0
        new_state.failed_problem = None
        new_state.warm_start = WarmStart(
            window_start=window_start,
            states=solution.states,
            controls=solution.controls,
            costates=solution.costates,
            riccati=solution.solution_pass,
        )
        return finish(
            STATUS_UPDATED, predicted_states=solution.states, innovation=innovation,
            state_estimate=state_estimate, state_covariance=0.5 * (state_covariance + state_covariance.T),
            start_state=reported_start, **solved,
        )  # fmt: skip

    # --- the stateful convenience -----------------------------------------------------------

    def reset(self) -> None:
        """Returns the convenience state to the initial one (before the first observation)."""
        self.state = self.initial_state()

    def update(self, observation: np.ndarray) -> UpdateReport:
        """Feeds one observation to the estimator's own state (see :meth:`advance`)."""
        self.state, report = self.advance(self.state, observation)
        return report

    def _shifted_start(
        self, solution: OCPSolution, sensitivity, shift: int, change: np.ndarray, covariance: np.ndarray,
        theta: np.ndarray, anchor: np.ndarray, start_process: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """xi and the filter's covariance moved ``shift`` steps along ``solution``, corrected to
        first order by ``change`` (of [theta; xi], this update's; zero after a skipped one).
        ``start_process`` is the Q_xi to add (default: the settings').

        The observation at the new window start was the update's target at that step, so it is
        not fused again, except by the re-anchoring at ``anchor`` (when finite and re-anchoring
        is on). P' = J P J' + N Q_xi N', J = [[I, 0], [N X_o, N Phi_o]], N the derivative of the
        projection onto the state manifold.
        """
        settings = self.filter_settings
        if start_process is None:
            start_process = settings.start_process_covariance
        s = self.model.parameter_size
        jump = np.concatenate([sensitivity.state[shift], sensitivity.initial_state[shift]], axis=1)
        moved = solution.states[shift] + jump @ change
        new_start = self.model.normalised_state(moved)
        J = np.eye(s + self.model.state_size)
        J[s:] = self.model.normalised_state_jacobian(moved) @ jump
        covariance = J @ covariance @ J.T
        tangent = self.model.normalised_state_jacobian(new_start)
        covariance[s:, s:] += tangent @ start_process @ tangent.T
        if settings.reanchor_inflation is not None and np.isfinite(anchor).all():
            new_start, covariance = self._reanchor(new_start, theta, covariance, anchor)
        return new_start, covariance

    def _held_start(
        self, new_state: EstimatorState, solution: OCPSolution, sensitivity, window_start: int, step: int,
        detector, covariance: np.ndarray, start_process: np.ndarray | None = None,
    ) -> bool:  # fmt: skip
        """After a skipped update (a missing or gated observation, an invalid filter update) whose
        solve converged: when the window moves at the next step, xi and ``covariance`` (the
        window's, before any detection's inflation) move along the solution into ``new_state``
        with no correction (theta held), so that what the filter knows of xi, and its
        correlation with theta, is kept rather than re-anchored at one observation.
        ``start_process`` is the shift's Q_xi (None: the settings'). Returns whether xi moved."""
        if not self.estimates_start_state or step + 1 >= self.horizon:
            return False
        next_start = self.window(step + 1, replace(new_state, detector=detector))[0]
        shift = next_start - window_start
        if not shift:
            return False
        change = np.zeros(self.model.parameter_size + self.model.state_size)
        new_state.start_estimate, new_state.covariance = self._shifted_start(
            solution,
            sensitivity,
            shift,
            change,
            covariance,
            new_state.theta,
            new_state.observations[next_start],
            start_process,
        )
        new_state.start_window = next_start
        return True

    def _start_process(self, state: EstimatorState, step: int) -> tuple[np.ndarray | None, str]:
        """The Q_xi of the window shift made at ``step`` from ``state`` and which it is
        (:mod:`oip_drake.start_boost`): the boosted one during a boost, the reduced one while
        the innovations are smooth, else None (the settings')."""
        if self._boost is None or state.boost is None:
            return None, START_DRIFT_SETTINGS
        if boosted(self._boost, state.boost, step):
            return self._boosted_start_process, START_DRIFT_BOOSTED
        if self._smooth_start_process is not None and smooth(self._boost, state.boost):
            return self._smooth_start_process, START_DRIFT_REDUCED
        return None, START_DRIFT_SETTINGS

    def observed_start_state(
        self, state: EstimatorState, observations: np.ndarray, window_start: int, step: int
    ) -> np.ndarray:
        """The OCP's start state for the window starting at ``window_start`` (see the module doc),
        from the ``observations`` received up to ``step`` and the warm start in ``state``.

        Measured, finite entries come from the observation at the window start; unmeasured
        velocities of measured positions from finite differences of the observed positions
        (central where the neighbours are observed); the others from the latest prediction of
        that state, then from the first later observation in the window (up to ``step``) that
        has them, then from the model's default initial state. With the gate on, the
        observation at ``step`` itself (not yet accepted) is left out of the filling.
        """
        n = self.model.state_size
        measured = list(self.measurement)
        last_row = step - 1 if self.innovation_gate is not None else step

        def observed(row: int) -> np.ndarray:
            full = np.full(n, np.nan)
            if 0 <= row <= last_row:
                full[measured] = observations[row]
            return full

        start = observed(window_start)
        if np.all(np.isfinite(start)):
            return start
        self._fill_velocities(start, observed(window_start - 1), observed(window_start + 1))
        warm = state.warm_start
        if warm is not None and 0 <= window_start - warm.window_start < warm.policy_states.shape[0]:
            predicted = warm.policy_states[window_start - warm.window_start]
            missing = ~np.isfinite(start)
            start[missing] = predicted[missing]
        for row in range(window_start + 1, last_row + 1):
            missing = ~np.isfinite(start)
            if not missing.any():
                break
            start[missing] = observed(row)[missing]
        missing = ~np.isfinite(start)
        start[missing] = self.model.default_initial_state()[missing]
        return start

    # --- internals --------------------------------------------------------------------------

    def _fill_velocities(self, start: np.ndarray, before: np.ndarray, after: np.ndarray) -> None:
        """Fills missing velocities of ``start`` from positions one step before and after it."""
        positions, velocities = self.model.position_state_indices, self.model.velocity_state_indices
        if not velocities:
            return
        for position, velocity in zip(positions, velocities, strict=True):
            if np.isfinite(start[velocity]):
                continue
            if np.isfinite(before[position]) and np.isfinite(after[position]):
                start[velocity] = (after[position] - before[position]) / (2 * self.dt)
            elif np.isfinite(start[position]) and np.isfinite(after[position]):
                start[velocity] = (after[position] - start[position]) / self.dt
            elif np.isfinite(start[position]) and np.isfinite(before[position]):
                start[velocity] = (start[position] - before[position]) / self.dt

    def _warm_guess(
        self, state: EstimatorState, window_start: int, start_state: np.ndarray
    ) -> tuple[np.ndarray | None, ...]:
        """The last solution (states, controls, costates) shifted to ``window_start``, states and
        controls moved by the PDP predictor; (None, None, None) for a cold start."""
        warm = state.warm_start
        if warm is None or warm.window_start > window_start:
            return None, None, None
        offset = window_start - warm.window_start
        guess = predicted_solution(
            warm.riccati, warm.states, warm.controls, warm.costates, offset, state.theta, start_state
        )
        if not all(np.isfinite(part).all() for part in guess):
            return None, None, None
        return guess

    def _retried_solve(
        self, state: EstimatorState, warm: bool, window_start: int, theta: np.ndarray,
        start_state: np.ndarray, horizon: int,
    ) -> tuple[OCPSolution | None, int]:  # fmt: skip
        """The retries of a failed solve, in this order until one converges:

        1. cold with the solver's own state guess, when the failed solve was warm (after a
           large correction the shifted solution can be a worse start);
        2. cold with the other state guess (see ``_other_guess_solver``): the two guesses
           (the straight line to the goal, the start state held) fail on different noisy
           starts;
        3. by continuation from the last solution (:meth:`_continued_solve`), when the failed
           solve was warm: it stays on that solution's branch, where a cold solve may land in
           another local minimum.

        A retry that raises LinAlgError counts as failed. Returns the last retry's solution
        (None if no retry returned one) and the solver iterations spent.
        """
        cold_solvers = [self.solver] if warm else []
        if self._other_guess_solver is not None:
            cold_solvers.append(self._other_guess_solver)
        solution, iterations = None, 0
        for solver in cold_solvers:
            try:
                solution = solver.solve(theta, start_state, horizon, parameter_sensitivity=True)
            except np.linalg.LinAlgError:
                continue
            iterations += solution.iterations
            if solution.converged:
                return solution, iterations
        if warm:
            continued, continued_iterations = self._continued_solve(
                state, window_start, theta, start_state, horizon
            )
            iterations += continued_iterations
            if continued is not None:
                solution = continued
        return solution, iterations

    def _continued_solve(
        self, state: EstimatorState, window_start: int, theta: np.ndarray, start_state: np.ndarray,
        horizon: int,
    ) -> tuple[OCPSolution | None, int]:  # fmt: skip
        """The OCP of (``theta``, ``start_state``) solved by continuation from the last solution.

        The last solution's tail from ``window_start`` on is optimal for its own theta from its
        own state there (the final time is fixed). Each continuation step moves theta and the
        start state a fraction of the way to this update's (the state's quaternion, if any,
        interpolated and normalised), warm-started from the step before; a step that fails is
        retried at half the length, at most CONTINUATION_HALVINGS times along the whole path
        (so at most 35 solves with the defaults). Returns the last solve (converged only if the
        path was followed to its end; None if a solve raised LinAlgError) and the solver
        iterations spent.
        """
        warm = state.warm_start
        offset = window_start - warm.window_start
        source_theta, source_start = warm.riccati.theta, warm.states[offset]
        states, controls = warm.states[offset:], warm.controls[offset:]
        costates = warm.costates[offset:]
        reached, increment, iterations = 0.0, 1.0 / CONTINUATION_STEPS, 0
        while True:
            target = min(1.0, reached + increment)
            if target == 1.0:
                path_theta, path_start = theta, start_state
            else:
                path_theta = source_theta + target * (theta - source_theta)
                path_start = self.model.normalised_state(source_start + target * (start_state - source_start))
            try:
                solution = self.solver.solve(
                    path_theta, path_start, horizon, initial_controls=controls, initial_states=states,
                    initial_costates=costates, parameter_sensitivity=target == 1.0,
                )  # fmt: skip
            except np.linalg.LinAlgError:
                return None, iterations
            iterations += solution.iterations
            if solution.converged and target == 1.0:
                return solution, iterations
            if solution.converged:
                reached = target
                states, controls, costates = solution.states, solution.controls, solution.costates
                continue
            increment /= 2.0
            if increment < 1.0 / (CONTINUATION_STEPS * 2**CONTINUATION_HALVINGS):
                return solution, iterations

    def _report(self, step: int, status: str, state: EstimatorState) -> UpdateReport:
        goal = state.theta[self.model.parameter_layout.goal_slice].copy()
        s = self.model.parameter_size
        return UpdateReport(
            step=step,
            status=status,
            theta=state.theta.copy(),
            covariance=state.covariance[:s, :s].copy(),
            goal=goal,
        )

    def _start_prior(self) -> np.ndarray:
        """xi's prior covariance at an anchoring (n x n): the start noise covariance (default R)
        on the measured entries, the settings' unmeasured variance elsewhere."""
        settings = self.filter_settings
        return on_measured_entries(
            settings.start_noise_covariance, self.measurement, self.model.state_size,
            settings.unmeasured_start_variance,
        )  # fmt: skip

    def _anchored(
        self, state: EstimatorState, observations: np.ndarray, window_start: int, step: int,
        start: np.ndarray | None = None,
    ) -> EstimatorState:  # fmt: skip
        """``state`` with xi taken from the observations at ``window_start`` (the fill rules for
        unmeasured entries; or ``start``, a start-state hypothesis, then recorded as the
        window's anchor) and its prior covariance (:meth:`_start_prior`, no correlation with
        theta)."""
        n, s = self.model.state_size, self.model.parameter_size
        covariance = np.zeros((s + n, s + n))
        covariance[:s, :s] = state.covariance[:s, :s]
        covariance[s:, s:] = self._start_prior()
        given = start is not None
        if not given:
            start = self.observed_start_state(state, observations, window_start, step)
        anchor = np.array(start, dtype=float)
        start, covariance = self._normalised_start(anchor, covariance)
        return replace(
            state, start_estimate=start, start_window=window_start, covariance=covariance,
            start_anchor=anchor if given else None, anchor_window=window_start if given else -1,
        )  # fmt: skip

    def _reanchor(self, start, theta, covariance, observation):
        """Fuses ``observation`` of the state at the new window start into xi (the start noise
        times ``reanchor_inflation``); theta and its covariance are held. An update that would
        make xi or P non-finite or P indefinite is dropped (xi stays propagated)."""
        s, n = self.model.parameter_size, self.model.state_size
        measured = list(self.measurement)
        H = np.zeros((len(measured), s + n))
        H[np.arange(len(measured)), [s + i for i in measured]] = 1.0
        settings = self.filter_settings
        innovation = observation - start[measured]
        noise = settings.reanchor_inflation * settings.start_noise_covariance
        try:
            held = np.arange(s + n) < s
            update = kalman_update(
                np.concatenate([theta, start]), covariance, H, innovation, noise, held=held
            )
        except np.linalg.LinAlgError:
            return start, covariance
        if not (_is_finite(update.theta) and _is_finite(update.covariance) and _is_psd(update.covariance)):
            return start, covariance
        return self._normalised_start(update.theta[s:], update.covariance)

    def _normalised_start(self, start: np.ndarray, covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """xi projected onto the state manifold, and the joint covariance mapped through the
        projection's derivative, so that the directions it removes carry no variance."""
        s = self.model.parameter_size
        transform = np.eye(covariance.shape[0])
        transform[s:, s:] = self.model.normalised_state_jacobian(start)
        covariance = transform @ covariance @ transform.T
        return self.model.normalised_state(start), 0.5 * (covariance + covariance.T)

    def _inflated_entries(self) -> np.ndarray:
        """The indices (in the filter's vector) of the entries a detection inflates."""
        layout = self.model.parameter_layout
        entries = np.arange(layout.goal_slice.start, layout.goal_slice.stop)
        if self.memory.inflated_entries == "goal-position":
            entries = entries[list(self.model.goal_position_indices)]
        return entries

    def _inflation_shape(self, state: EstimatorState, entries: np.ndarray) -> np.ndarray:
        """D: the block of ``state``'s P0 (or the filter settings') for ``entries``, divided by
        the largest P0 variance of the goal's position entries (of ``entries``, for a model
        without goal positions), so that the added variance is in the goal position's units
        squared (also when the whole goal block is inflated). When those variances are all zero,
        D is the identity."""
        initial = state.initial_covariance
        if initial is None:
            initial = self.filter_settings.initial_covariance
        positions = np.asarray(self.model.goal_position_parameter_indices, dtype=int)
        if positions.size == 0:  # a model without goal positions inflates the whole goal block
            positions = np.asarray(entries)
        largest = float(np.max(np.diag(initial)[positions])) if positions.size else 0.0
        if largest > 0:
            return initial[np.ix_(entries, entries)] / largest
        return np.eye(len(entries))

    def _inflated_goal(self, covariance: np.ndarray, state: EstimatorState, variance: float) -> np.ndarray:
        """``covariance`` after a detected switch: the inflated goal entries (the goal's position
        entries, or the whole goal block; :attr:`AdaptiveMemory.inflated_entries`) get
        ``variance`` times P0's shape D added (:meth:`_inflation_shape`), their correlations
        with every other entry removed."""
        entries = self._inflated_entries()
        inflated = covariance.copy()
        block = inflated[np.ix_(entries, entries)].copy()
        inflated[entries, :] = 0.0
        inflated[:, entries] = 0.0
        inflated[np.ix_(entries, entries)] = block + variance * self._inflation_shape(state, entries)
        return inflated

    def _inflation_variance(
        self,
        state: EstimatorState,
        sensitivity: np.ndarray,
        innovation: np.ndarray,
        process: np.ndarray | None,
        normalised_innovation: float,
    ) -> float:
        """The variance a detection adds (:attr:`AdaptiveMemory.inflation_rule`), from the
        detecting update's measurement derivative, innovation (and its normalised value) and
        prior covariance."""
        memory = self.memory
        full = memory.full_inflation_level * len(innovation)
        if memory.inflation_rule == "fixed" or normalised_innovation > full:
            return memory.goal_variance
        entries = self._inflated_entries()
        prior = state.covariance if process is None else state.covariance + process
        base = self._inflated_goal(prior, state, 0.0)
        goal_columns = sensitivity[:, entries]
        base_covariance = sensitivity @ base @ sensitivity.T + self.filter_settings.measurement_covariance
        goal_covariance = goal_columns @ self._inflation_shape(state, entries) @ goal_columns.T
        return matched_inflation(
            innovation, 0.5 * (base_covariance + base_covariance.T), goal_covariance, memory.goal_variance
        )

    @property
    def estimates_start_state(self) -> bool:
        """Whether the filter estimates the window's start state (see ``start_state``)."""
        return estimates_start_state(self.start_state, self.residual_convention)


def _same_problem(problem: tuple, failed: tuple | None) -> bool:
    """Whether the solver inputs ``problem`` are exactly those of the ``failed`` solve."""
    if failed is None or len(problem) != len(failed):
        return False
    for part, other in zip(problem, failed, strict=True):
        array = isinstance(part, np.ndarray)
        if array != isinstance(other, np.ndarray):
            return False
        if not np.array_equal(part, other) if array else part != other:
            return False
    return True


def _validated_memory(memory) -> int | AdaptiveMemory | None:
    """``memory`` as T_m (int), None or :class:`AdaptiveMemory` ("adaptive": its defaults)."""
    if memory is None or isinstance(memory, AdaptiveMemory):
        return memory
    if memory == "adaptive":
        return AdaptiveMemory()
    if is_count(memory):
        return int(memory)
    raise ValueError(f"memory: expected an integer >= 1, None or 'adaptive', got {memory!r}")


def _block_diagonal(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    out = np.zeros((first.shape[0] + second.shape[0],) * 2)
    out[: first.shape[0], : first.shape[0]] = first
    out[first.shape[0] :, first.shape[0] :] = second
    return out


def _log_likelihood(update: FilterUpdate) -> float:
    """log N(e; 0, S) of an update's innovation e."""
    S = update.innovation_covariance
    _, log_determinant = np.linalg.slogdet(S)
    return -0.5 * (update.normalised_innovation + log_determinant + S.shape[0] * np.log(2 * np.pi))


def resolved_unmeasured_variance(value, model_default: np.ndarray) -> np.ndarray:
    """The prior variances (one per state entry) that
    :attr:`FilterSettings.unmeasured_start_variance` ``value`` sets; None takes
    ``model_default``, the model's (:meth:`ControlModel.unmeasured_start_variance`). A
    ValueError names the field otherwise."""
    model_default = np.array(model_default, dtype=float)
    if value is None:
        return model_default
    return positive_numbers(value, model_default.size, "unmeasured_start_variance", "state entry")


def _is_finite(array: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(array)))


def _is_psd(matrix: np.ndarray) -> bool:
    """Symmetric positive semi-definite up to round-off.

    A Cholesky factorisation that succeeds settles it (a third of the eigenvalues' cost: this
    check runs twice per update); only a matrix it refuses, e.g. a singular PSD one, needs the
    smallest eigenvalue. A non-finite matrix is not one (Cholesky would pass NaN through).
    """
    if not np.all(np.isfinite(matrix)):
        return False
    try:
        np.linalg.cholesky(matrix)
        return True
    except np.linalg.LinAlgError:
        pass
    scale = max(1.0, float(np.abs(matrix).max()))
    return bool(np.linalg.eigvalsh(matrix).min() >= -1e-12 * scale)


def _psd_matrix(value, size: int, name: str, positive_definite: bool, rows: str | None = None) -> np.ndarray:
    """``value`` as a symmetric positive (semi-)definite ``size`` x ``size`` matrix, else ValueError
    naming it (``rows`` explains the size)."""
    matrix = np.array(value, dtype=float)
    if matrix.shape != (size, size):
        why = f" ({rows})" if rows else ""
        raise ValueError(f"{name}: expected a {size}x{size} matrix{why}, got shape {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        raise ValueError(f"{name}: expected finite numbers")
    if not np.allclose(matrix, matrix.T, rtol=1e-10, atol=1e-14):
        raise ValueError(f"{name}: expected a symmetric matrix")
    smallest = np.linalg.eigvalsh(matrix).min() if size else 0.0
    scale = max(1.0, np.abs(matrix).max())
    if positive_definite and smallest <= 0:
        raise ValueError(f"{name}: expected a positive definite matrix (smallest eigenvalue {smallest:g})")
    if smallest < -1e-12 * scale:
        raise ValueError(
            f"{name}: expected a positive semi-definite matrix (smallest eigenvalue {smallest:g})"
        )
    return matrix


def _with_goal_walk(
    process: np.ndarray | None, walk: float, goal_positions: Sequence[int], size: int
) -> np.ndarray | None:
    """``process`` (s x s, None: 0) with ``walk`` added on the goal's position entries."""
    if walk == 0 or not goal_positions:
        return process
    total = np.zeros((size, size)) if process is None else process.copy()
    total[goal_positions, goal_positions] += walk
    return total


def _validated_filter(
    settings: FilterSettings,
    s: int,
    measurement_size: int,
    start_size: int | None = None,
    measured: Sequence[int] | None = None,
    *,
    model_unmeasured_variance: np.ndarray,
) -> FilterSettings:
    if not isinstance(settings, FilterSettings):
        raise TypeError(f"filter_settings: expected FilterSettings, got {type(settings).__name__}")
    floor = settings.floor
    if not (is_real(floor) and np.isfinite(floor) and floor >= 0):
        raise ValueError(f"floor: expected a non-negative number, got {floor!r}")
    relative_floor = settings.relative_floor
    if relative_floor is not None and not (
        isinstance(relative_floor, numbers.Real)
        and not isinstance(relative_floor, bool)
        and 0 <= relative_floor < 1
    ):
        raise ValueError(f"relative_floor: expected None or a number in [0, 1), got {relative_floor!r}")
    Q = settings.process_covariance
    n = measurement_size if start_size is None else start_size
    Q_xi = settings.start_process_covariance
    R = _psd_matrix(
        settings.measurement_covariance,
        measurement_size,
        "measurement_covariance (R)",
        positive_definite=True,
        rows="one row per measured entry: the settings and the estimator need the same measurement",
    )
    start_noise = settings.start_noise_covariance
    start_noise = (
        R
        if start_noise is None
        else _psd_matrix(start_noise, measurement_size, "start_noise_covariance", positive_definite=True)
    )
    if Q_xi is None:
        Q_xi = np.zeros((n, n)) if measured is None else on_measured_entries(start_noise, measured, n)
    inflation = settings.reanchor_inflation
    if inflation is not None and not (
        isinstance(inflation, (int, float)) and np.isfinite(inflation) and inflation >= 1
    ):
        raise ValueError(f"reanchor_inflation: expected None or a number >= 1, got {inflation!r}")
    variance = resolved_unmeasured_variance(settings.unmeasured_start_variance, model_unmeasured_variance)
    hypothesis_steps = settings.start_hypothesis_steps
    if not (
        isinstance(hypothesis_steps, (int, np.integer))
        and not isinstance(hypothesis_steps, bool)
        and hypothesis_steps >= 0
    ):
        raise ValueError(f"start_hypothesis_steps: expected an integer >= 0, got {hypothesis_steps!r}")
    walk = settings.goal_random_walk
    if walk is not None and not (is_real(walk) and np.isfinite(walk) and walk >= 0):
        raise ValueError(f"goal_random_walk: expected None or a non-negative number, got {walk!r}")
    boost = settings.start_process_boost
    if boost is not None and not isinstance(boost, StartProcessBoost):
        raise ValueError(
            f"start_process_boost: expected None or a StartProcessBoost, got {type(boost).__name__}"
        )
    return FilterSettings(
        initial_covariance=_psd_matrix(
            settings.initial_covariance, s, "initial_covariance (P0)", positive_definite=False
        ),
        measurement_covariance=R,
        process_covariance=None
        if Q is None
        else _psd_matrix(Q, s, "process_covariance (Q)", positive_definite=False),
        floor=float(floor),
        unmeasured_start_variance=variance,
        reanchor_inflation=None if inflation is None else float(inflation),
        start_process_covariance=_psd_matrix(Q_xi, n, "start_process_covariance", positive_definite=False),
        start_noise_covariance=start_noise,
        relative_floor=None if relative_floor is None else float(relative_floor),
        start_hypothesis_steps=int(hypothesis_steps),
        start_process_boost=boost,
        goal_random_walk=None if walk is None else float(walk),
    )
