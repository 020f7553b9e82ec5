"""A run recorded into a self-contained Meshcat HTML file (Drake's Meshcat recording + StaticHtml).

:func:`write_meshcat_html` draws a simulated or replayed run in Drake's ``Meshcat`` and records
one animation frame per step: the agent's body moving along its true (or recorded) path, the
observations seen so far, the estimator's current predicted trajectory, the goal estimate with
its 2-sigma ellipsoid (from the goal-position block of the covariance) and the true goal. The
animation is published and saved with ``Meshcat.StaticHtml()``: one HTML file that opens in a
browser without a server (use the animation controls at the top right to play it).

Meshcat serves on localhost only while recording and is shut down afterwards. Nothing else in
the package imports this module, so the core never starts Meshcat.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.geometry import Box, Meshcat, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix

from oip_drake.model import ControlModel

_AGENT = Rgba(0.15, 0.35, 0.85, 1.0)
_PATH = Rgba(0.15, 0.35, 0.85, 0.35)
_OBSERVATION = Rgba(0.2, 0.2, 0.2, 0.9)
_PREDICTION = Rgba(0.95, 0.55, 0.05, 1.0)
_ESTIMATE = Rgba(0.85, 0.1, 0.1, 1.0)
_ELLIPSOID = Rgba(0.85, 0.1, 0.1, 0.25)
_TRUE_GOAL = Rgba(0.1, 0.7, 0.2, 1.0)


@dataclass
class RunFrames:
    """What one run shows, per step k = 0 .. T - 1, in 3-D positions (missing axes are 0).

    Args:
        dt: the sample period (s); one animation frame per step.
        true_position: (T, 3) the agent's true (or recorded) position.
        observed_position: (T, 3) the observed position, NaN where not observed.
        goal_estimate: (T, 3) the estimator's goal position estimate.
        goal_covariance: (T, 3, 3) the covariance of ``goal_estimate`` (drawn as its 2-sigma
            ellipsoid).
        true_goal: (T, 3) the true goal position, or None when it is not known.
        predicted: step -> (N, 3) the estimator's predicted trajectory at that step.
        attitude: (T, 4) the body's unit quaternions [w, x, y, z], or None (drawn unrotated).
    """

    dt: float
    true_position: np.ndarray  # (T, 3)
    observed_position: np.ndarray  # (T, 3), NaN where not observed
    goal_estimate: np.ndarray  # (T, 3)
    goal_covariance: np.ndarray  # (T, 3, 3)
    true_goal: np.ndarray | None = None  # (T, 3)
    predicted: dict[int, np.ndarray] = field(default_factory=dict)  # step -> (N, 3)
    attitude: np.ndarray | None = None  # (T, 4) unit quaternions [w, x, y, z], or None

    @property
    def steps(self) -> int:
        """T, the number of steps (frames) of the run."""
        return int(self.true_position.shape[0])


def _pad3(array: np.ndarray) -> np.ndarray:
    array = np.asarray(array, dtype=float)
    out = np.zeros((*array.shape[:-1], 3))
    size = min(3, array.shape[-1])
    out[..., :size] = array[..., :size]
    return out


def _pad_covariance(covariance: np.ndarray) -> np.ndarray:
    covariance = np.asarray(covariance, dtype=float)
    size = min(3, covariance.shape[-1])
    out = np.zeros((covariance.shape[0], 3, 3))
    out[:, :size, :size] = covariance[:, :size, :size]
    return out


def _attitude(model: ControlModel, states: np.ndarray) -> np.ndarray | None:
    """The body's quaternion for models with a [qw, qx, qy, qz] block in the state."""
    names = tuple(model.state_names)
    if ("qw", "qx", "qy", "qz") not in {names[i : i + 4] for i in range(max(len(names) - 3, 0))}:
        return None
    start = names.index("qw")
    return states[:, start : start + 4]


def _goal_position_covariance(model: ControlModel, covariance: np.ndarray) -> np.ndarray:
    """(T, p, p) blocks of the goal's position entries of P (T, s, s)."""
    indices = model.goal_position_parameter_indices
    return covariance[:, indices][:, :, indices]


def frames_from_arrays(
    model: ControlModel,
    dt: float,
    true_state: np.ndarray,
    observation: np.ndarray,
    goal_estimate: np.ndarray,
    covariance: np.ndarray,
    true_goal: np.ndarray | None,
    predicted: dict[int, np.ndarray],
) -> RunFrames:
    """Frames from per-step full states (T, n), observations as full states (NaN where not
    measured), goal estimates (T, goal size), covariances (T, s, s) and true goals.

    Args:
        model: the run's model; picks the position entries of states and goals.
        dt: the sample period (s).
        true_state: (T, n) the true (or recorded) states.
        observation: (T, n) the observations as full states, NaN where not measured.
        goal_estimate: (T, goal size) the estimator's goal estimates.
        covariance: (T, s, s) the estimator's full parameter covariances P; its goal-position
            block gives the ellipsoids.
        true_goal: (T, goal size) the true goals, or None when not known.
        predicted: step -> (N, n) the estimator's predicted states at that step.
    """
    positions = list(model.position_state_indices)
    goal_positions = list(model.goal_position_indices)
    return RunFrames(
        dt=float(dt),
        true_position=_pad3(true_state[:, positions]),
        observed_position=_pad3(observation[:, positions]),
        goal_estimate=_pad3(goal_estimate[:, goal_positions]),
        goal_covariance=_pad_covariance(_goal_position_covariance(model, covariance)),
        true_goal=None if true_goal is None else _pad3(true_goal[:, goal_positions]),
        predicted={k: _pad3(v[:, positions]) for k, v in predicted.items()},
        attitude=_attitude(model, true_state),
    )


def frames_from_simulation(results) -> RunFrames:
    """Frames of :class:`oip_drake.diagrams.SimulationResults` (simulated with every step's
    prediction kept, ``snapshot_steps=range(T)``, and the full covariance logged).

    Args:
        results: the simulation's results; its true states are the path drawn.
    """
    model = results.scenario.model_instance()
    return frames_from_arrays(
        model, results.scenario.dt, results.true_state, results.observation, results.goal_estimate,
        results.parameter_covariance, results.true_goal, results.predicted_trajectories,
    )  # fmt: skip


def frames_from_replay(results) -> RunFrames:
    """Frames of :class:`oip_drake.replay.ReplayResults` (the recorded states as the true path).

    Args:
        results: the replay's results; missing recorded entries are drawn as 0, and the true
            goal (when its settings give one) is held fixed over the run.
    """
    model = results.model
    steps = results.steps
    true_goal = None
    if results.settings.true_goal is not None:
        goal = np.array(results.goal_estimate[0], dtype=float)
        goal[list(model.goal_position_indices)] = results.true_goal_position
        true_goal = np.tile(goal, (steps, 1))
    recorded = np.nan_to_num(results.recorded_state[:steps], nan=0.0)
    observation = np.full((steps, model.state_size), np.nan)
    observation[:, list(results.measurement)] = results.observation[:steps]
    return frames_from_arrays(
        model, results.sampled.dt, recorded, observation, results.goal_estimate, results.covariance,
        true_goal, results.predicted_trajectories,
    )  # fmt: skip


def start_meshcat() -> Meshcat:
    """A Meshcat server on localhost only (a free port from 7000)."""
    params = MeshcatParams()
    params.host = "localhost"
    return Meshcat(params)


def _ellipsoid_pose(center: np.ndarray, covariance: np.ndarray) -> tuple[RigidTransform, list[float]]:
    """The pose and 2-sigma semi-axes of the ellipsoid of ``covariance`` around ``center``."""
    values, vectors = np.linalg.eigh(0.5 * (covariance + covariance.T))
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] = -vectors[:, 0]
    axes = [float(max(2.0 * np.sqrt(max(value, 0.0)), 1e-3)) for value in values]
    return RigidTransform(RotationMatrix(vectors), center), axes


def record(meshcat: Meshcat, frames: RunFrames) -> None:
    """Draws ``frames`` into ``meshcat`` and records one animation frame per step."""
    meshcat.Delete()
    meshcat.SetObject("/run/agent", Box(0.4, 0.4, 0.08), _AGENT)
    meshcat.SetLine("/run/true_path", frames.true_position.T, 2.0, _PATH)
    meshcat.SetObject("/run/goal_estimate/center", Sphere(0.08), _ESTIMATE)
    meshcat.SetObject("/run/goal_ellipsoid", Sphere(1.0), _ELLIPSOID)
    if frames.true_goal is not None:
        meshcat.SetObject("/run/true_goal", Sphere(0.12), _TRUE_GOAL)
    observed = [k for k in range(frames.steps) if np.all(np.isfinite(frames.observed_position[k]))]
    for k in observed:
        path = f"/run/observations/{k:04d}"
        meshcat.SetObject(path, Sphere(0.04), _OBSERVATION)
        meshcat.SetTransform(path, RigidTransform(frames.observed_position[k]))
    predictions = sorted(frames.predicted)
    for k in predictions:
        if frames.predicted[k].shape[0] >= 2:
            meshcat.SetLine(f"/run/predicted/{k:04d}", frames.predicted[k].T, 3.0, _PREDICTION)
    meshcat.StartRecording(frames_per_second=1.0 / frames.dt, set_visualizations_while_recording=False)
    shown = None
    for k in range(frames.steps):
        time = k * frames.dt
        rotation = RotationMatrix()
        if frames.attitude is not None and np.all(np.isfinite(frames.attitude[k])):
            q = frames.attitude[k] / np.linalg.norm(frames.attitude[k])
            rotation = RotationMatrix(Quaternion(q))
        meshcat.SetTransform("/run/agent", RigidTransform(rotation, frames.true_position[k]), time)
        estimate = frames.goal_estimate[k]
        if np.all(np.isfinite(estimate)):
            meshcat.SetTransform("/run/goal_estimate", RigidTransform(estimate), time)
            if np.all(np.isfinite(frames.goal_covariance[k])):
                pose, axes = _ellipsoid_pose(estimate, frames.goal_covariance[k])
                meshcat.SetTransform("/run/goal_ellipsoid", pose, time)
                meshcat.SetProperty("/run/goal_ellipsoid", "scale", axes, time)
        if frames.true_goal is not None:
            meshcat.SetTransform("/run/true_goal", RigidTransform(frames.true_goal[k]), time)
        for j in observed:
            if j == k or (k == 0 and j > 0):
                meshcat.SetProperty(f"/run/observations/{j:04d}", "visible", j <= k, time)
        latest = max((j for j in predictions if j <= k), default=None)
        if latest != shown:
            for j in predictions:
                if frames.predicted[j].shape[0] >= 2 and (k == 0 or j in (shown, latest)):
                    meshcat.SetProperty(f"/run/predicted/{j:04d}", "visible", j == latest, time)
            shown = latest
    meshcat.StopRecording()
    meshcat.PublishRecording()


def write_meshcat_html(frames: RunFrames, path: str | Path, meshcat: Meshcat | None = None) -> Path:
    """Records ``frames`` and writes the self-contained HTML file ``path``; returns the path.

    Args:
        frames: what to draw (see :func:`frames_from_simulation`, :func:`frames_from_replay`).
        path: the HTML file to write (its folder is created).
        meshcat: a Meshcat to record into (its scene is replaced); default None starts a
            localhost-only one for this call and shuts it down afterwards.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    viewer = start_meshcat() if meshcat is None else meshcat
    try:
        record(viewer, frames)
        path.write_text(viewer.StaticHtml(), encoding="utf-8")
    finally:
        if meshcat is None:
            del viewer
    return path
