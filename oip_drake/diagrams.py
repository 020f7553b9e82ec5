"""Builders of the canonical diagrams, and headless simulation of a scenario with Drake's Simulator.

Simulation diagram::

    GoalSwitchingAgent --<input>--> plant --state--> ObservationNoise --observation--> IntentionEstimator
          ^                            |
          +----------state-------------+

(``<input>`` is named after the model's input, e.g. ``thrusts``.) One built diagram serves every
scenario of the same structure (:func:`structure_key`): :meth:`SimulationDiagram.create_context`
puts a scenario's true dynamics, start state, goal schedule, noise seed and initial guess into a
fresh Context.

Replay diagram: a ``TrajectorySource`` of recorded states feeding the ``IntentionEstimator``.

Timing: the plant, the noise and the estimator act at k dt; the agent re-plans at (k - 1/2) dt,
once the plant has reached x[k]. Loggers publish at k dt *before* that time's updates, so the
plant's state logged at k dt is x[k] and the estimate after the update at k is logged at (k + 1) dt.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, MatrixGain, TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from oip_drake.estimator import resolved_relative_floor
from oip_drake.measurement import selection_matrix
from oip_drake.model import ControlModel
from oip_drake.ocp import NewtonOptions
from oip_drake.plain_json import plain, plain_counts
from oip_drake.scenarios import Scenario
from oip_drake.systems.agent import GoalSwitchingAgent
from oip_drake.systems.estimator import IntentionEstimator, read_status_log
from oip_drake.systems.lifetime import release
from oip_drake.systems.noise import ObservationNoise
from oip_drake.systems.plant import (
    make_plant,
    plant_state_port_name,
    plant_takes_defaults,
    set_plant_parameters,
    set_plant_state,
)

DIAGRAM_NAMES = ("simulation", "replay")


@dataclass
class SimulationDiagram:
    """A built diagram and named handles to its systems and loggers, so that callers need not
    look systems up by name; the systems a diagram lacks are None.

    Args:
        diagram: the built Drake diagram.
        model: the agent's control model.
        scenario: the scenario it was built for (None for a replay diagram).
        plant: the plant system.
        agent: the :class:`~oip_drake.systems.agent.GoalSwitchingAgent`.
        noise: the :class:`~oip_drake.systems.noise.ObservationNoise`.
        source: the ``TrajectorySource`` of recorded states (replay diagram).
        estimator: the :class:`~oip_drake.systems.estimator.IntentionEstimator`.
        loggers: logger name -> its ``VectorLogSink`` (see :func:`logged`).
        own_plant: True when the plant is the scenario's own (not one the caller supplied):
            :meth:`create_context` then sets its dynamics parameters and start state.
    """

    diagram: Diagram
    model: ControlModel
    scenario: Scenario | None
    plant: object | None = None
    agent: GoalSwitchingAgent | None = None
    noise: ObservationNoise | None = None
    source: TrajectorySource | None = None
    estimator: IntentionEstimator | None = None
    loggers: dict[str, VectorLogSink] = field(default_factory=dict)
    own_plant: bool = True

    def create_context(self, seed: int | None = None, scenario: Scenario | None = None):
        """A fresh context for ``scenario`` (default: the one the diagram was built for).

        ``scenario`` must have the diagram's structure (:func:`structure_key`); its true
        dynamics parameters and start state go to the plant, its true theta and goal schedule to
        the agent, its initial guess (theta_0, P0) to the estimator and its noise seed (or
        ``seed``) to the observation noise.
        """
        scenario = self.scenario if scenario is None else scenario
        context = self.diagram.CreateDefaultContext()
        if scenario is None:
            return context
        if self.scenario is not None and structure_key(scenario) != structure_key(self.scenario):
            differences = "; ".join(
                f"{field} {theirs!r} against {ours!r}"
                for field, theirs, ours in zip(
                    STRUCTURE_FIELDS, structure_key(scenario), structure_key(self.scenario), strict=True
                )
                if theirs != ours
            )
            raise ValueError(
                f"scenario {scenario.name!r}: its structure differs from that of the scenario the "
                f"diagram was built for ({differences}); build a diagram for it"
            )
        model = self.model
        true_theta = scenario.true_theta_array(model)
        if self.plant is not None and self.own_plant:
            plant_context = self.plant.GetMyMutableContextFromRoot(context)
            dynamics = true_theta[model.parameter_layout.slices["dynamics"]]
            set_plant_parameters(model, self.plant, plant_context, dynamics)
            set_plant_state(model, self.plant, plant_context, scenario.initial_state_array(model))
        if self.agent is not None:
            agent_context = self.agent.GetMyMutableContextFromRoot(context)
            self.agent.set_true_theta(agent_context, true_theta)
            self.agent.set_goal_schedule(agent_context, scenario.goal_schedule_full(model))
        if self.noise is not None:
            noise_seed = scenario.noise.seed if seed is None else seed
            self.noise.set_seed(self.noise.GetMyMutableContextFromRoot(context), noise_seed)
        if self.estimator is not None:
            estimator_context = self.estimator.GetMyMutableContextFromRoot(context)
            self.estimator.set_initial_theta(estimator_context, scenario.initial_theta(model))
            self.estimator.set_initial_covariance(
                estimator_context, scenario.filter_settings(model).initial_covariance
            )
        return context


#: What each entry of :func:`structure_key` is, for messages.
STRUCTURE_FIELDS = (
    "model", "dt", "horizon", "memory", "noise.kind", "noise.sigma", "noise.first_step", "filter.R",
    "filter.Q", "filter.floor", "filter.R_start", "filter.Q_start", "filter.start_hypothesis_steps",
    "filter.start_process_boost", "filter.Q_goal_position", "relative floor", "residual_convention",
    "measurement", "number of goals", "start_state",
)  # fmt: skip


def structure_key(scenario: Scenario) -> tuple:
    """What fixes the structure of a scenario's simulation diagram.

    Scenarios with equal keys share one built diagram; they may differ in name, true theta,
    start state, goals (not their number), noise seed, initial guess and P0.
    """
    settings = scenario.filter
    return (
        scenario.model, scenario.dt, scenario.horizon, scenario.memory, scenario.noise.kind,
        scenario.noise.sigma, scenario.noise.first_step, settings.R, settings.Q, settings.floor,
        settings.R_start, settings.Q_start, settings.start_hypothesis_steps, settings.start_process_boost,
        settings.Q_goal_position,
        resolved_relative_floor(settings.relative_floor, scenario.residual_convention),
        scenario.residual_convention, scenario.measurement,
        len(scenario.goal_schedule), scenario.start_state,
    )  # fmt: skip


def build_intention_prediction_diagram(
    scenario: Scenario, plant=None, solver_options: NewtonOptions | None = None
) -> SimulationDiagram:
    """The simulation diagram of ``scenario``: agent, plant, observation noise, estimator, loggers.

    The plant is the scenario model's (:func:`oip_drake.systems.plant.make_plant`) with the
    scenario's true dynamics parameters and start state as its defaults. ``plant`` replaces it
    (it needs an input port named ``model.input_port_name`` and a state output port named
    ``state``, and keeps its own parameters and state). ``solver_options`` configure the
    estimator's Newton OCP solver (default: :class:`~oip_drake.ocp.NewtonOptions`).
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    model = scenario.model_instance()
    dt = scenario.dt
    true_theta = scenario.true_theta_array(model)
    own_plant = plant is None
    if own_plant and plant_takes_defaults(model):
        dynamics = true_theta[model.parameter_layout.slices["dynamics"]]
        plant = make_plant(model, dt, scenario.initial_state_array(model), dynamics)
    elif own_plant:
        plant = make_plant(model, dt)
    state_port = plant_state_port_name(model) if own_plant else "state"
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", plant)
    agent = builder.AddNamedSystem(
        "agent",
        GoalSwitchingAgent(model, dt, scenario.horizon, true_theta, scenario.goal_schedule_full(model)),
    )
    measured = scenario.measurement_indices(model)
    noise = builder.AddNamedSystem(
        "observation_noise",
        ObservationNoise(
            len(measured),
            dt,
            scenario.noise.kind,
            scenario.noise.sigma,
            scenario.noise.seed,
            scenario.noise.first_step,
        ),
    )
    estimator = builder.AddNamedSystem(
        "intention_estimator",
        IntentionEstimator(
            model, dt=dt, horizon=scenario.horizon, memory=scenario.memory,
            initial_theta=scenario.initial_theta(model), filter_settings=scenario.filter_settings(model),
            residual_convention=scenario.residual_convention, solver_options=solver_options,
            measurement=measured, start_state=scenario.start_state,
        ),
    )  # fmt: skip
    state = plant.GetOutputPort(state_port)
    builder.Connect(agent.GetOutputPort(model.input_port_name), plant.GetInputPort(model.input_port_name))
    builder.Connect(state, agent.GetInputPort("state"))
    if scenario.measurement == "full":
        builder.Connect(state, noise.GetInputPort("state"))
    else:
        # y = S x: the measured entries of the plant's state, before the noise.
        selector = builder.AddNamedSystem(
            "measurement", MatrixGain(selection_matrix(measured, model.state_size))
        )
        builder.Connect(state, selector.get_input_port())
        builder.Connect(selector.get_output_port(), noise.GetInputPort("state"))
    builder.Connect(noise.GetOutputPort("observation"), estimator.GetInputPort("observation"))
    loggers = {
        "true_state": LogVectorOutput(state, builder, dt),
        "observation": LogVectorOutput(noise.GetOutputPort("observation"), builder, dt),
        "true_goal": LogVectorOutput(agent.GetOutputPort("current_goal"), builder, dt),
    }
    loggers.update(_log_estimator(builder, estimator, dt))
    for name, logger in loggers.items():
        logger.set_name(f"{name}_logger")
    diagram = builder.Build()
    diagram.set_name("intention_prediction")
    return SimulationDiagram(
        diagram, model, scenario, plant, agent, noise, None, estimator, loggers, own_plant=own_plant
    )


#: The estimator outputs that the simulation and replay diagrams log.
ESTIMATOR_LOGS = (
    "goal_estimate",
    "parameter_estimate",
    "parameter_covariance",
    "state_estimate",
    "state_covariance",
    "status",
)


def _log_estimator(builder, estimator: IntentionEstimator, dt: float) -> dict[str, VectorLogSink]:
    return {name: LogVectorOutput(estimator.GetOutputPort(name), builder, dt) for name in ESTIMATOR_LOGS}


def build_replay_diagram(
    times,
    observations,
    estimator: IntentionEstimator | None = None,
) -> SimulationDiagram:
    """A ``TrajectorySource`` of recorded observations (one column per sample) feeding ``estimator``.

    Called as ``build_replay_diagram(times, observations, estimator)`` with ``times`` (K,) the
    estimator's sample times 0, dt, ..., (K - 1) dt (it updates at these; other times raise a
    ValueError) and ``observations`` (K, size of the estimator's input), or as
    ``build_replay_diagram(recording, estimator)`` with a
    :class:`~oip_drake.recordings.SampledRecording` at the estimator's period, whose measured
    entries it plays. The source holds each sample (zero-order hold) from half a period before its
    time stamp, so the estimator's update at a sample time reads that sample, not its neighbour.
    """
    recording = None
    if estimator is None:
        recording, estimator = times, observations
        if not (hasattr(recording, "observations") and hasattr(recording, "dt")):
            raise TypeError(
                "build_replay_diagram: expected (times, observations, estimator) or (recording, "
                f"estimator); got a {type(recording).__name__} where the recording goes"
            )
    if not isinstance(estimator, IntentionEstimator):
        raise TypeError(f"estimator: expected an IntentionEstimator, got {type(estimator).__name__}")
    if recording is not None:
        if abs(recording.dt - estimator.dt) > 1e-12:
            raise ValueError(
                f"recording: resampled at {recording.dt:g} s, the estimator runs at {estimator.dt:g} s"
            )
        times = recording.times
        observations = recording.observations(estimator.model, estimator.estimator.measurement)
    times = np.asarray(times, dtype=float)
    observations = np.asarray(observations, dtype=float)
    size = estimator.GetInputPort("observation").size()
    if observations.ndim != 2 or observations.shape[1] != size:
        raise ValueError(f"observations: expected shape (K, {size}), got {observations.shape}")
    if times.shape != (observations.shape[0],) or times.shape[0] < 2 or np.any(np.diff(times) <= 0):
        raise ValueError("times: expected at least 2 strictly increasing sample times, one per observation")
    # The estimator updates at 0, dt, 2 dt, ...: sample k must be the observation at k dt.
    grid = estimator.dt * np.arange(times.shape[0])
    off_grid = np.flatnonzero(np.abs(times - grid) > 1e-6 * estimator.dt)
    if off_grid.size:
        k = int(off_grid[0])
        raise ValueError(
            f"times: expected the estimator's sample times 0, dt, 2 dt, ... (dt = {estimator.dt:g} s), "
            f"one per observation; sample {k} is at {times[k]:g} s, not {grid[k]:g} s (shift the "
            "recording to start at 0 and resample it at dt, e.g. with oip_drake.recordings)"
        )
    builder = DiagramBuilder()
    half_period = 0.5 * estimator.dt
    # A zero-order hold holds its last segment past the end: repeat the last sample once.
    breaks = np.append(times - half_period, times[-1] + half_period)
    trajectory = PiecewisePolynomial.ZeroOrderHold(breaks, np.vstack([observations, observations[-1:]]).T)
    source = builder.AddNamedSystem("recording", TrajectorySource(trajectory))
    builder.AddNamedSystem("intention_estimator", estimator)
    builder.Connect(source.get_output_port(), estimator.GetInputPort("observation"))
    loggers = {"observation": LogVectorOutput(source.get_output_port(), builder, estimator.dt)}
    loggers.update(_log_estimator(builder, estimator, estimator.dt))
    for name, logger in loggers.items():
        logger.set_name(f"{name}_logger")
    diagram = builder.Build()
    diagram.set_name("replay")
    return SimulationDiagram(
        diagram, estimator.model, None, source=source, estimator=estimator, loggers=loggers
    )


def run_to_end(handles: SimulationDiagram, steps: int, context=None):
    """Runs the Simulator on the diagram of ``handles`` through the updates at 0 .. (steps - 1) dt
    from ``context`` (default: a fresh one of :meth:`SimulationDiagram.create_context`); returns
    the context at the end.

    It stops at steps * dt, where the loggers publish the result of the last update.
    """
    context = handles.create_context() if context is None else context
    simulator = Simulator(handles.diagram, context)
    simulator.Initialize()
    simulator.AdvanceTo(steps * handles.estimator.dt)
    return simulator.get_context()


#: Loggers of estimator outputs: their value after the update at k is published at (k + 1) dt.
_AFTER_UPDATE = frozenset(ESTIMATOR_LOGS)


def logged(handles: SimulationDiagram, context, name: str, steps: int) -> np.ndarray:
    """Logger ``name`` of ``handles`` in the simulated ``context``, per step k = 0 .. steps - 1,
    as a (steps, size) array (NaN where nothing was logged).

    Signals (state, observation, true goal) are taken at k dt; estimator outputs after the
    update at k, i.e. at (k + 1) dt. Samples off that grid (a ``ForcedPublish`` between two
    ``AdvanceTo`` calls, a Simulator publishing at every step) are left out: they would
    otherwise overwrite a step's row with a value from later in its period.
    """
    log = handles.loggers[name].FindLog(context)
    data = log.data().T
    dt = handles.estimator.dt
    lag = 1 if name in _AFTER_UPDATE else 0
    out = np.full((steps, data.shape[1]), np.nan)
    for time, row in zip(log.sample_times(), data, strict=True):
        periods = time / dt
        if abs(periods - round(periods)) > 1e-6:
            continue
        k = round(periods) - lag
        if 0 <= k < steps:
            out[k] = row
    return out


@dataclass
class SimulationResults:
    """The outcome of one simulation: the arrays of ``results.json`` (docs/results-file.md), each
    indexed by step k = 0 .. T - 1 and holding the values after the estimator's update at k.

    Args:
        scenario: the scenario simulated.
        steps: 0 .. T - 1.
        goal_estimate: (T, g) the goal block of the estimate theta.
        true_goal: (T, g) the agent's goal in force at k.
        goal_error: (T,) err13, the squared norm of ``goal_estimate - true_goal``.
        goal_position_error: (T,) err3, the same over the goal's position entries.
        update_seconds: (T,) the wall time of the update at k (s).
        solver_iterations: (T,) the Newton iterations of the update's OCP solve.
        start_hypotheses: (T,) the start-state hypotheses run at the update (1 without a
            comparison; see ``FilterSettings.start_hypothesis_steps``).
        theta: (T, s) the whole estimate.
        parameter_variance: (T, s) the diagonal of its covariance P.
        status: (T,) each step's outcome (``initial``, ``updated`` or a ``skipped-...`` reason).
        true_state: (T, n) the agent's state at k.
        observation: (T, n) what the estimator saw (noise included; NaN where not measured).
        predicted_trajectories: step -> the OCP's predicted trajectory (N + 1, n) at that step.
        timings: the per-step seconds of the update's parts ("ocp_seconds", "pdp_seconds",
            "filter_seconds").
        parameter_covariance: (T, s, s) the full covariance P after each update, or None.
        state_estimate: (T, n) the estimator's filtered estimate of the agent's current state, or
            None.
        state_variance: (T, n) the diagonal of that estimate's covariance, or None.
        memory: (T,) the memory in use at each update (k - window start; NaN where the step made
            no update).
        detections: the goal switches adaptive memory detected, ``[{"step",
            "statistic", "inflation"}, ...]``.
        boost_detections: the steps at which the start-state drift boost detected a change of
            course (``filter.start_process_boost``); empty without it.
        start_drift: (T,) which Q_xi each step's window shift added (``UpdateReport.start_drift``:
            "settings", "boosted", "reduced"; "" where the window did not move).
    """

    scenario: Scenario
    steps: np.ndarray
    goal_estimate: np.ndarray
    true_goal: np.ndarray
    goal_error: np.ndarray
    goal_position_error: np.ndarray
    update_seconds: np.ndarray
    solver_iterations: np.ndarray
    theta: np.ndarray
    parameter_variance: np.ndarray
    status: list[str]
    true_state: np.ndarray
    observation: np.ndarray
    predicted_trajectories: dict[int, np.ndarray] = field(default_factory=dict)
    timings: dict[str, np.ndarray] = field(default_factory=dict)
    parameter_covariance: np.ndarray | None = None
    state_estimate: np.ndarray | None = None
    state_variance: np.ndarray | None = None
    memory: np.ndarray | None = None
    detections: list[dict] = field(default_factory=list)
    start_hypotheses: np.ndarray | None = None
    boost_detections: list[int] = field(default_factory=list)
    start_drift: list[str] = field(default_factory=list)

    def to_json_dict(self) -> dict:
        """Plain JSON (non-finite numbers as null), with extra keys for plotting."""
        model = self.scenario.model_instance()
        switch_steps = [step for step, _ in self.scenario.goal_schedule_full(model) if step > 0]
        return {
            "scenario": self.scenario.to_dict(),
            "steps": self.steps.tolist(),
            "goal_estimate": plain(self.goal_estimate),
            "true_goal": plain(self.true_goal),
            "goal_error": plain(self.goal_error),
            "goal_position_error": plain(self.goal_position_error),
            "update_seconds": plain(self.update_seconds),
            "solver_iterations": plain_counts(self.solver_iterations),
            "start_hypotheses": plain_counts(self.start_hypotheses),
            "theta": plain(self.theta),
            "parameter_variance": plain(self.parameter_variance),
            "status": list(self.status),
            "true_state": plain(self.true_state),
            "observation": plain(self.observation),
            "switch_steps": switch_steps,
            "dt": self.scenario.dt,
            "position_state_indices": list(model.position_state_indices),
            "position_names": [model.state_names[i] for i in model.position_state_indices],
            "position_unit": model.position_unit,
            "goal_position_indices": list(model.goal_position_indices),
            "parameter_labels": list(model.parameter_layout.labels),
            "predicted_trajectories": {str(k): plain(v) for k, v in self.predicted_trajectories.items()},
            **self._state_estimate_json(),
            "memory_in_use": None if self.memory is None else plain(self.memory),
            "detections": list(self.detections),
            "boost_detections": list(self.boost_detections),
            "start_drift": list(self.start_drift),
            **{name: plain(values) for name, values in self.timings.items()},
        }

    def _state_estimate_json(self) -> dict:
        if self.state_estimate is None:
            return {}
        return {"state_estimate": plain(self.state_estimate), "state_variance": plain(self.state_variance)}

    def write_json(self, path: str | Path) -> Path:
        """Writes :meth:`to_json_dict` to ``path`` (folders created) as ``results.json``; returns it."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json_dict(), allow_nan=False))
        return path


def simulate(
    scenario: Scenario,
    seed: int | None = None,
    snapshot_steps: tuple[int, ...] = (),
    solver_options: NewtonOptions | None = None,
    handles: SimulationDiagram | None = None,
) -> SimulationResults:
    """Simulates ``scenario`` through its Drake diagram with the Simulator (headless).

    ``seed`` overrides the scenario's noise seed. The estimator's predicted trajectory is kept
    at each step of ``snapshot_steps``. ``solver_options`` configure the estimator's OCP solver.
    ``handles``: a built diagram of the same structure to reuse (a fresh Context is made for
    ``scenario``; ``solver_options`` are then the diagram's); without it one is built, used and
    released.
    """
    if seed is not None:  # the results record the seed in use
        scenario = scenario.with_overrides(noise=replace(scenario.noise, seed=seed))
    own = handles is None
    if own:
        handles = build_intention_prediction_diagram(scenario, solver_options=solver_options)
    try:
        steps = scenario.horizon
        context = handles.create_context(None, scenario)
        handles.estimator.profile.clear()
        simulator = Simulator(handles.diagram, context)
        simulator.Initialize()
        estimator_context = handles.estimator.GetMyContextFromRoot(context)
        predicted = {}
        for k in sorted(step for step in set(snapshot_steps) if 0 <= step < steps):
            simulator.AdvanceTo((k + 0.25) * scenario.dt)
            predicted[k] = np.array(handles.estimator.get_memory(estimator_context).predicted_trajectory)
        simulator.AdvanceTo(steps * scenario.dt)
        results = results_from_logs(handles, context, steps, predicted)
        results.scenario = scenario
        return results
    finally:
        if own:
            release(handles.diagram)  # nothing of the diagram escapes; see oip_drake.systems.lifetime


def _full_size(observation: np.ndarray, handles: SimulationDiagram) -> np.ndarray:
    """Observations of a partial measurement as full states, NaN in the entries not measured."""
    measured = list(handles.estimator.estimator.measurement)
    full = np.full((observation.shape[0], handles.model.state_size), np.nan)
    full[:, measured] = observation
    return full


def results_from_logs(handles: SimulationDiagram, context, steps: int, predicted=None) -> SimulationResults:
    """The :class:`SimulationResults` of ``steps`` steps read from the loggers of ``handles`` in
    the simulated ``context``, with the ``predicted`` trajectories (step -> (N + 1, n)) kept
    during the run; the errors, variances and status names are derived from the logs."""
    model = handles.model
    goal_estimate = logged(handles, context, "goal_estimate", steps)
    true_goal = logged(handles, context, "true_goal", steps)
    theta = logged(handles, context, "parameter_estimate", steps)
    covariance = logged(handles, context, "parameter_covariance", steps)
    status = read_status_log(logged(handles, context, "status", steps))
    s = model.parameter_size
    variance = covariance.reshape(steps, s, s).diagonal(axis1=1, axis2=2)
    difference = goal_estimate - true_goal
    positions = list(model.goal_position_indices)
    timings = handles.estimator.profile.series(steps)
    return SimulationResults(
        scenario=handles.scenario,
        steps=np.arange(steps),
        goal_estimate=goal_estimate,
        true_goal=true_goal,
        goal_error=np.sum(difference**2, axis=1),
        goal_position_error=np.sum(difference[:, positions] ** 2, axis=1),
        update_seconds=timings["update_seconds"],
        solver_iterations=status.solver_iterations,
        start_hypotheses=status.start_hypotheses,
        theta=theta,
        parameter_variance=variance,
        status=status.names,
        true_state=logged(handles, context, "true_state", steps),
        observation=_full_size(logged(handles, context, "observation", steps), handles),
        predicted_trajectories=predicted or {},
        timings={name: timings[name] for name in ("ocp_seconds", "pdp_seconds", "filter_seconds")},
        parameter_covariance=covariance.reshape(steps, s, s),
        state_estimate=logged(handles, context, "state_estimate", steps),
        state_variance=logged(handles, context, "state_covariance", steps)
        .reshape(steps, model.state_size, model.state_size)
        .diagonal(axis1=1, axis2=2),
        memory=status.memory,
        detections=status.detections,
        boost_detections=status.boost_detections,
        start_drift=status.start_drift,
    )
