"""Replay of a recorded run through the estimator: recording -> resample -> replay diagram -> results.

The recording (see :mod:`oip_drake.recordings`) is cropped, resampled at the estimator's period,
turned into the measured entries of the model's state and played by a Drake ``TrajectorySource``
into an :class:`~oip_drake.systems.IntentionEstimator` (:func:`oip_drake.diagrams.build_replay_diagram`)
under the Simulator. Steps inside a gap of the recording are NaN: the estimator skips them and
says so in ``status``. The results hold the goal estimate with its covariance per step, the
predicted trajectory at three times and, given the true goal, the goal error; without one, the
distance of the goal estimate to the last recorded position.
"""

from __future__ import annotations

import json
import math
import numbers
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from oip_drake.adaptive_memory import AdaptiveMemory, memory_json
from oip_drake.diagrams import build_replay_diagram, logged
from oip_drake.estimator import FilterSettings, resolved_relative_floor
from oip_drake.measurement import measurement_indices
from oip_drake.model import ControlModel, check_model
from oip_drake.models import get_model
from oip_drake.plain_json import plain, plain_counts
from oip_drake.recordings import Recording, SampledRecording, read_recording
from oip_drake.scenarios import MAX_MAGNITUDE, check_run_memory
from oip_drake.systems.estimator import IntentionEstimator, read_status_log
from oip_drake.systems.lifetime import release
from oip_drake.validation import is_real, positive_number

#: Defaults of a replay (the filter's are those the replay tests use for a 5 mm noisy recording).
DEFAULT_DT = 0.1
#: The longest recording (in steps at dt) that replays with the default horizon, the whole
#: recording; a longer one needs an explicit horizon. Why: each update solves the OCP to the
#: final time, so the run time grows with the square of the length, and a log whose time stamps
#: are not in seconds resamples to far more steps than meant.
MAX_DEFAULT_REPLAY_STEPS = 500
#: The measurement the error message above quotes.
SLOW_REPLAY_EXAMPLE = (
    "the ground robot's 10 s log replays in 0.7 s, its 30 s log in 13 s on a shared 2-core machine"
)
DEFAULT_MEMORY = 10
DEFAULT_P0 = 1e-7
DEFAULT_P0_GOAL_POSITION = 0.01
DEFAULT_R = 1e-4


@dataclass(frozen=True)
class ReplaySettings:
    """How a recording is replayed. ``None`` for ``dt`` means the model's ``default_dt`` (0.1 s
    where it has none). ``None`` for ``horizon`` puts the final time T at the last resampled step
    of the window (T = steps - 1: the recorded agent arrives at the end of the data); a given
    ``horizon`` shorter than that replays only T steps. ``window`` is (start, end) in s after the
    first sample.

    Args:
        dt: the estimator's period (s), or None.
        window: (start, end) s after the first sample (end None: to the end), or None for all.
        measurement: "full", "position", "xy" or state indices: what the estimator observes.
        interpolation: "nearest" or "linear" resampling.
        velocities: add finite-difference velocities and body rates to the resampled states.
        horizon: T in steps, or None.
        memory: T_m in steps, None for the full horizon, or adaptive memory ("adaptive" or an
            ``AdaptiveMemory``).
        P0: the initial variance of the entries of theta other than the goal's position entries.
        P0_goal_position: the initial variance of the goal's position entries.
        R: the measurement variance (R I).
        Q_start: the start state's random-walk variance per window shift (Q_xi = Q_start I),
            or None for the estimator's default (R on the measured entries). The default 0 suits
            a recording with one goal: on the simulated 100 Hz flight of examples/replay_csv.py,
            measured in x, y, the goal estimate ends 0.0046 m from the goal with 0, 2.7 m with R.
        Q_goal_position: the goal's random-walk variance per estimator step (dt) on its position
            entries (Q on those entries of theta, 0 elsewhere), with which the estimate follows
            a goal switch; 0 (the default) suits a recording with one goal. (The estimator's own
            default, 1e-4 with a moving window, is not used here: on simulated motion-capture
            logs it did not help after a goal switch and cost on one-goal logs; see
            docs/replay.md for measured figures.)
        initial_goal: the initial goal guess (position entries or the full goal), or None for the
            model's default.
        true_goal: the known goal (position entries or the full goal), or None.
        residual_convention: "paper" or "reference-code".
        start_state: where each window's OCP starts, "estimated" (jointly with theta) or
            "observed" (the observation there, unmeasured entries filled).
        relative_floor: the fraction of its initial guess below which no non-goal entry of theta
            is moved (see :class:`~oip_drake.estimator.FilterSettings`); None: the convention's
            default (3 % with "paper", 0 with "reference-code").
        start_hypothesis_steps: the steps over which the model's other start-state hypotheses
            run beside the observed start (:class:`~oip_drake.estimator.FilterSettings`; offered
            only for a very noisy measured attitude); 0 turns them off.
    """

    dt: float | None = None
    window: tuple[float, float | None] | None = None
    measurement: str | Sequence[int] = "xy"
    interpolation: str = "nearest"
    velocities: bool = False
    horizon: int | None = None
    memory: int | str | AdaptiveMemory | None = DEFAULT_MEMORY
    P0: float = DEFAULT_P0
    P0_goal_position: float = DEFAULT_P0_GOAL_POSITION
    R: float = DEFAULT_R
    Q_start: float | None = 0.0
    Q_goal_position: float = 0.0
    initial_goal: Sequence[float] | None = None
    true_goal: Sequence[float] | None = None
    residual_convention: str = "paper"
    start_state: str = "estimated"
    relative_floor: float | None = None
    start_hypothesis_steps: int = 10


@dataclass
class ReplayResults:
    """Per-step arrays of one replay (step k = 0 .. steps - 1, estimates after the update at k).

    Args:
        model: the model replayed.
        settings: the settings used.
        sampled: the resampled recording played.
        measurement: the measured state indices.
        horizon: T.
        goal_estimate: (steps, goal size).
        theta: (steps, s).
        covariance: (steps, s, s), P after each update.
        status: each step's outcome.
        update_seconds: wall time of each update (s).
        solver_iterations: Newton iterations of each update.
        start_hypotheses: the start-state hypotheses run at each update (1 without a comparison).
        observation: what the estimator saw (steps, measured entries).
        recorded_state: the resampled states (steps, n), NaN where not recorded.
        predicted_trajectories: step -> the predicted trajectory at that step.
        available_steps: the resampled steps of the window (None: as many as replayed).
        memory: the memory in use at each update (k - window start; NaN without an update).
        detections: adaptive memory's detected switches, ``[{"step",
            "statistic", "inflation"}, ...]``.
    """

    model: ControlModel
    settings: ReplaySettings
    sampled: SampledRecording
    measurement: tuple[int, ...]
    horizon: int
    goal_estimate: np.ndarray
    theta: np.ndarray
    covariance: np.ndarray  # (steps, s, s)
    status: list[str]
    update_seconds: np.ndarray
    solver_iterations: np.ndarray
    observation: np.ndarray
    recorded_state: np.ndarray
    predicted_trajectories: dict[int, np.ndarray] = field(default_factory=dict)
    available_steps: int | None = None  # resampled steps of the window (None: as many as replayed)
    memory: np.ndarray | None = None
    detections: list[dict] = field(default_factory=list)
    start_hypotheses: np.ndarray | None = None

    @property
    def steps(self) -> int:
        """The number of steps replayed."""
        return int(self.goal_estimate.shape[0])

    @property
    def goal_position_estimate(self) -> np.ndarray:
        """(steps, p): the position entries of the goal estimate."""
        return self.goal_estimate[:, list(self.model.goal_position_indices)]

    @property
    def true_goal_position(self) -> np.ndarray | None:
        """The position entries of ``settings.true_goal``, or None when it is not known."""
        goal = self.settings.true_goal
        return None if goal is None else _goal_position(self.model, goal, "true_goal")

    @property
    def recorded_steps(self) -> int:
        """The resampled steps of the window; by default the last is the final time T, not replayed."""
        return self.steps if self.available_steps is None else int(self.available_steps)

    @property
    def cut_by_horizon(self) -> bool:
        """Whether the horizon ends before the data (steps of the recording were not replayed)."""
        return self.steps < self.recorded_steps - 1

    @property
    def last_position(self) -> np.ndarray:
        """The last recorded value of each of the model's position entries over the replayed steps
        (NaN for an entry the recording does not have, e.g. z of a ``time,x,y`` log)."""
        positions = self.recorded_state[:, list(self.model.position_state_indices)]
        last = np.full(positions.shape[1], np.nan)
        for i, column in enumerate(positions.T):
            finite = np.flatnonzero(np.isfinite(column))
            if finite.size:
                last[i] = column[finite[-1]]
        return last

    def goal_distance(self) -> np.ndarray:
        """||goal position estimate - true goal position|| per step (m); NaN without a true goal."""
        truth = self.true_goal_position
        if truth is None:
            return np.full(self.steps, np.nan)
        return np.linalg.norm(self.goal_position_estimate - truth, axis=1)

    def planar_goal_distance(self) -> np.ndarray:
        """(steps,): the x, y distance of the goal estimate from the true goal (m; NaN if unknown)."""
        truth = self.true_goal_position
        if truth is None:
            return np.full(self.steps, np.nan)
        return np.linalg.norm(self.goal_position_estimate[:, :2] - truth[:2], axis=1)

    def distance_to_last_position(self) -> np.ndarray:
        """||goal position estimate - last recorded position|| per step (m) over the position
        entries the recording has (NaN if it has none)."""
        last = self.last_position
        recorded = np.isfinite(last)
        if not recorded.any():
            return np.full(self.steps, np.nan)
        return np.linalg.norm(self.goal_position_estimate[:, recorded] - last[recorded], axis=1)

    def goal_position_covariance(self) -> np.ndarray:
        """(steps, p, p): the covariance of the goal's position entries."""
        rows = self.model.goal_position_parameter_indices
        return self.covariance[:, rows][:, :, rows]

    def to_json_dict(self) -> dict:
        """Plain JSON (non-finite numbers as null)."""
        model, settings, sampled = self.model, self.settings, self.sampled
        s = model.parameter_size
        truth = self.true_goal_position
        skipped = [
            {"step": k, "status": status}
            for k, status in enumerate(self.status)
            if status.startswith("skipped")
        ]
        names = model.state_names
        result = {
            "model": model.name,
            "source": sampled.source,
            "dt": sampled.dt,
            "horizon": self.horizon,
            "recorded_steps": self.recorded_steps,
            "memory": memory_json(settings.memory),
            "measurement": list(self.measurement),
            "measurement_names": [names[i] for i in self.measurement],
            "interpolation": sampled.interpolation,
            "velocities": sampled.velocities,
            "window": None if settings.window is None else list(settings.window),
            "filter": {
                "P0": _plain_number(settings.P0),
                "P0_goal_position": _plain_number(settings.P0_goal_position),
                "R": _plain_number(settings.R),
                "Q_start": _plain_number(settings.Q_start),
                "Q_goal_position": _plain_number(settings.Q_goal_position),
                "relative_floor": resolved_relative_floor(
                    settings.relative_floor, settings.residual_convention
                ),
                "start_hypothesis_steps": settings.start_hypothesis_steps,
            },
            "residual_convention": settings.residual_convention,
            "start_state": settings.start_state,
            "timing": sampled.timing.to_dict(),
            "steps": list(range(self.steps)),
            "times": plain(sampled.times[: self.steps]),
            "goal_estimate": plain(self.goal_estimate),
            "goal_position_covariance": plain(self.goal_position_covariance()),
            "theta": plain(self.theta),
            "parameter_variance": plain(self.covariance.reshape(self.steps, s * s)[:, :: s + 1]),
            "parameter_labels": list(model.parameter_layout.labels),
            "status": list(self.status),
            "skipped_steps": skipped,
            "update_seconds": plain(self.update_seconds),
            "solver_iterations": plain_counts(self.solver_iterations),
            "start_hypotheses": plain_counts(self.start_hypotheses),
            "memory_in_use": None if self.memory is None else plain(self.memory),
            "detections": list(self.detections),
            "observation": plain(self.observation),
            "recorded_state": plain(self.recorded_state),
            "recorded_path": plain(sampled.recorded_positions),
            "state_names": list(names),
            "position_state_indices": list(model.position_state_indices),
            "position_names": [names[i] for i in model.position_state_indices],
            "position_unit": model.position_unit,
            "goal_position_indices": list(model.goal_position_indices),
            "last_recorded_position": plain(self.last_position),
            "distance_to_last_position": plain(self.distance_to_last_position()),
            "predicted_trajectories": {str(k): plain(v) for k, v in self.predicted_trajectories.items()},
            "true_goal": None if truth is None else plain(truth),
            "goal_distance": None if truth is None else plain(self.goal_distance()),
            "planar_goal_distance": None if truth is None else plain(self.planar_goal_distance()),
            "goal_position_error": None if truth is None else plain(self.goal_distance() ** 2),
        }
        result["final"] = {
            "step": self.steps - 1,
            "goal_position_estimate": plain(self.goal_position_estimate[-1]),
            "distance_to_last_position": plain(self.distance_to_last_position()[-1]),
            "goal_distance": None if truth is None else plain(self.goal_distance()[-1]),
            "planar_goal_distance": None if truth is None else plain(self.planar_goal_distance()[-1]),
        }
        return result

    def write(self, out_dir: str | os.PathLike, plots: bool = True) -> list[Path]:
        """Writes ``results.json`` and (``plots``) the replay figures into ``out_dir``; without
        ``plots``, figures an earlier replay left there are removed (they show other results)."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        data = self.to_json_dict()
        path = out_dir / "results.json"
        path.write_text(json.dumps(data, allow_nan=False))
        written = [path]
        from oip_drake.plotting import REPLAY_FIGURES, remove_stale_figures, save_replay_figures

        if plots:
            written += save_replay_figures(data, out_dir)
        else:
            remove_stale_figures(out_dir, REPLAY_FIGURES)
        return written


def replay(
    recording: Recording | SampledRecording | str | os.PathLike,
    model: ControlModel | str,
    settings: ReplaySettings | None = None,
    every_prediction: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> ReplayResults:
    """Replays ``recording`` (a file, a raw or a resampled recording) through the estimator.

    The predicted trajectory is kept at the steps of :func:`snapshot_steps`, or at every step
    with ``every_prediction`` (e.g. for a Meshcat recording). ``progress(done, steps)`` is called
    after each step's update (the command line prints a progress line from it).

    The default horizon is the whole recording, and each update solves the OCP to its end, so the
    run time grows with the square of the length: a recording of more than
    :data:`MAX_DEFAULT_REPLAY_STEPS` steps needs an explicit ``horizon`` (or a ``window``, a
    larger ``dt``).

    Args:
        recording: a CSV path, a :class:`~oip_drake.recordings.Recording`, or a
            :class:`~oip_drake.recordings.SampledRecording` at the estimator's period.
        model: a registered model name or a model instance.
        settings: the :class:`ReplaySettings` (default: all defaults).

    Returns:
        The :class:`ReplayResults`; ``.write(folder)`` writes results.json and the figures.
    """
    settings = ReplaySettings() if settings is None else settings
    model = get_model(model) if isinstance(model, str) else model
    if not isinstance(model, ControlModel):
        raise TypeError(f"model: expected a ControlModel or a model name, got {type(model).__name__}")
    check_model(model)  # a user's model: its attributes are used before the estimator is built
    horizon = settings.horizon
    if horizon is not None and (
        isinstance(horizon, bool) or not isinstance(horizon, numbers.Integral) or horizon < 2
    ):
        raise ValueError(f"horizon: expected an integer >= 2 (steps), got {horizon!r}")
    if horizon is not None:
        check_run_memory(model, horizon)
    for name in ("P0", "P0_goal_position", "R", "Q_goal_position"):
        value = getattr(settings, name)
        if is_real(value) and abs(value) > MAX_MAGNITUDE:
            raise ValueError(f"{name}: expected a magnitude <= {MAX_MAGNITUDE:g}, got {value:g}")
    positive_number(settings.Q_goal_position, "Q_goal_position", allow_zero=True)
    goal = model.default_goal_guess() if settings.initial_goal is None else settings.initial_goal
    theta = model.theta_with_goal(model.default_theta(), _full_goal(model, goal, "initial_goal"))
    if settings.true_goal is not None:
        _goal_position(model, settings.true_goal, "true_goal")
    dt = settings.dt if settings.dt is not None else getattr(model, "default_dt", DEFAULT_DT)
    dt = model.checked_dt(dt)  # before the file is read
    if isinstance(recording, (str, os.PathLike)):
        recording = read_recording(recording)
    span = None  # the seconds the (cropped) data covers, when the raw recording is at hand
    if isinstance(recording, SampledRecording):
        if settings.window is not None:
            raise ValueError("window: crop the raw recording, not a resampled one")
        if abs(recording.dt - dt) > 1e-12:
            raise ValueError(
                f"dt: the recording is resampled at {recording.dt:g} s, the estimator runs at {dt:g} s"
            )
        sampled = recording
    else:
        if settings.window is not None:
            recording = recording.crop(*settings.window)
        sampled = recording.resample(dt, settings.interpolation, settings.velocities)
        span = float(recording.relative_times[-1])
    indices = measurement_indices(model, settings.measurement)
    available = sampled.steps
    default_horizon = horizon is None
    if default_horizon:
        if available < 3:
            raise ValueError(
                f"recording: a replay needs at least 3 steps at dt = {dt:g} s (2 updates and the final "
                f"time), got {available}"
            )
        horizon = available - 1  # the final time at the last step: the agent arrives there
        if (
            span is not None
            and model.exceeds_max_horizon(horizon, dt)
            and not model.exceeds_max_horizon(math.floor(span / dt + 1e-9), dt)
        ):
            # Only the resampling's last step (up to half a recorded period after the data)
            # passes the model's limit: the final time is the last step within it.
            horizon = math.floor(model.max_horizon_seconds / dt * (1 + 1e-9))
    horizon = int(horizon)
    # The model's limit first: a default horizon it refuses would otherwise be told to pass the
    # generic length check with a horizon of up to MAX_DEFAULT_REPLAY_STEPS.
    _check_model_horizon(model, horizon, dt, "recording" if default_horizon else "horizon")
    if default_horizon:
        if horizon > MAX_DEFAULT_REPLAY_STEPS:
            raise ValueError(
                f"recording: {horizon} steps at dt = {dt:g} s ({horizon * dt:g} s); the default horizon "
                f"is the whole recording and each update solves the OCP to its end, so the run time "
                f"grows with the square of the length ({SLOW_REPLAY_EXAMPLE}); "
                f"replay a part of it (ReplaySettings.window, --window), or give a horizon "
                f"(ReplaySettings.horizon, --horizon; at most {MAX_DEFAULT_REPLAY_STEPS} steps replay "
                f"without it), or a larger dt (ReplaySettings.dt, --dt; are the time stamps in seconds?)"
            )
        check_run_memory(model, horizon)  # a long log, or a slow one resampled at a small dt
    steps = min(available, horizon)
    if steps < 2:
        raise ValueError(f"recording: a replay needs at least 2 samples at dt = {dt:g} s, got {steps}")
    sampled = sampled.head(steps)
    filter_settings = FilterSettings.from_scalars(
        model, P0=settings.P0, P0_goal_position=settings.P0_goal_position, R=settings.R,
        measurement_size=len(indices), Q_start=settings.Q_start, relative_floor=settings.relative_floor,
        Q_goal_position=settings.Q_goal_position,
    )  # fmt: skip
    filter_settings = replace(filter_settings, start_hypothesis_steps=settings.start_hypothesis_steps)
    estimator = IntentionEstimator(
        model, dt=dt, horizon=horizon, memory=settings.memory, initial_theta=theta,
        filter_settings=filter_settings, residual_convention=settings.residual_convention,
        measurement=indices, start_state=settings.start_state,
    )  # fmt: skip
    handles = build_replay_diagram(sampled, estimator)
    context = handles.diagram.CreateDefaultContext()
    simulator = Simulator(handles.diagram, context)
    simulator.Initialize()
    estimator_context = estimator.GetMyContextFromRoot(context)
    predicted = {}
    kept = set(range(steps) if every_prediction else snapshot_steps(steps))
    for k in range(steps):
        simulator.AdvanceTo((k + 0.25) * dt)  # just after the update at k (chunks change nothing)
        if k in kept:
            predicted[k] = np.array(estimator.get_memory(estimator_context).predicted_trajectory)
        if progress is not None:
            progress(k + 1, steps)
    simulator.AdvanceTo(steps * dt)

    status = read_status_log(logged(handles, context, "status", steps))
    s = model.parameter_size
    results = ReplayResults(
        model=model,
        settings=settings,
        sampled=sampled,
        measurement=indices,
        horizon=horizon,
        goal_estimate=logged(handles, context, "goal_estimate", steps),
        theta=logged(handles, context, "parameter_estimate", steps),
        covariance=logged(handles, context, "parameter_covariance", steps).reshape(steps, s, s),
        status=status.names,
        update_seconds=estimator.profile.series(steps)["update_seconds"],
        solver_iterations=status.solver_iterations,
        start_hypotheses=status.start_hypotheses,
        observation=logged(handles, context, "observation", steps),
        recorded_state=sampled.states(model),
        predicted_trajectories=predicted,
        available_steps=available,
        memory=status.memory,
        detections=status.detections,
    )
    release(handles.diagram)  # nothing of the diagram escapes; see oip_drake.systems.lifetime
    return results


def snapshot_steps(steps: int) -> tuple[int, ...]:
    """Three steps at which the predicted trajectory is kept: a third, two thirds and the end."""
    return tuple(sorted({max(1, round(steps * fraction) - 1) for fraction in (1 / 3, 2 / 3, 1.0)}))


def _plain_number(value: float | None) -> float | None:
    """A setting's number as a Python float for results.json (a numpy scalar is not JSON)."""
    return None if value is None else float(value)


def _goal_position(model: ControlModel, goal: Sequence[float], name: str) -> np.ndarray:
    return _full_goal(model, goal, name)[list(model.goal_position_indices)]


def _check_model_horizon(model: ControlModel, horizon: int, dt: float, field: str) -> None:
    """ValueError naming ``field`` when ``horizon`` steps of ``dt`` are longer than the model's
    :attr:`~oip_drake.model.ControlModel.max_horizon_seconds` (its OCP has no solution there)."""
    if not model.exceeds_max_horizon(horizon, dt):
        return
    limit = model.max_horizon_seconds
    longest = math.floor(limit / dt * (1 + 1e-9))
    raise ValueError(
        f"{field}: a horizon of {horizon} steps at dt = {dt:g} s ({horizon * dt:g} s) is longer than the "
        f"{limit:g} s over which {model.name}'s OCP has a solution (beyond, its cost is unbounded below "
        f"and every update fails); replay a part of the recording (ReplaySettings.window, --window) "
        f"or give a horizon of at most {longest} steps (ReplaySettings.horizon, --horizon)"
        + ("; are the time stamps in seconds?" if field == "recording" else "")
    )


def _full_goal(model: ControlModel, goal: Sequence[float], name: str) -> np.ndarray:
    """The full goal vector of ``goal`` given by its position entries or in full."""
    try:
        goal = np.array(goal, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected numbers, got {goal!r}") from None
    positions = len(model.goal_position_indices)
    if goal.shape[0] == model.goal_size:
        full = goal
    elif goal.shape[0] == positions:
        full = np.array(model.default_goal_guess(), dtype=float)
        full[list(model.goal_position_indices)] = goal
    else:
        sizes = sorted({positions, model.goal_size})
        raise ValueError(f"{name}: expected {' or '.join(map(str, sizes))} numbers, got {goal.shape[0]}")
    if not np.all(np.isfinite(full)):
        raise ValueError(f"{name}: expected finite numbers")
    if np.max(np.abs(full)) > MAX_MAGNITUDE:
        raise ValueError(f"{name}: expected magnitudes <= {MAX_MAGNITUDE:g}, got {goal.tolist()}")
    return full
