"""The figures of a run: files are written, have the expected size and shape, leave no figure open."""

from __future__ import annotations

import math

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pytest

from oip_drake import plotting

T = 30
SWITCH = 15
GOALS = ([4.0, 3.0, 0.0, 0.0], [1.0, 5.0, 0.0, 0.0])


def _none_if_nonfinite(value: float) -> float | None:
    return value if math.isfinite(value) else None


@pytest.fixture
def results() -> dict:
    """A synthetic point-mass-like run: n = 4 (x, y, vx, vy), two goals, a switch at step 15."""
    rng = np.random.default_rng(0)
    steps = np.arange(T)
    true_goal = np.array([GOALS[0] if k < SWITCH else GOALS[1] for k in steps])
    angle = np.linspace(0.0, 1.5, T)
    true_state = np.column_stack([3 * np.sin(angle), 4 * (1 - np.cos(angle)), np.cos(angle), np.sin(angle)])
    observation = true_state + 0.05 * rng.standard_normal(true_state.shape)
    estimate = true_goal + np.exp(-0.2 * (steps % SWITCH))[:, None] * np.array([2.0, -1.5, 1.5, 1.0])
    difference = estimate - true_goal
    goal_error = (difference**2).sum(axis=1)
    goal_position_error = (difference[:, :2] ** 2).sum(axis=1)
    goal_error[[3, 4]] = np.nan
    goal_position_error[-1] = 0.0
    predictions = {
        str(k): (true_state[k : k + 8] + 0.1 * rng.standard_normal((min(8, T - k), 4))).tolist()
        for k in (5, 20)
    }
    predictions["20"][2] = [None, None, None, None]
    return {
        "scenario": {"name": "synthetic-two-goals", "dt": 0.1},
        "steps": steps.tolist(),
        "goal_estimate": estimate.tolist(),
        "true_goal": true_goal.tolist(),
        "goal_error": [_none_if_nonfinite(v) for v in goal_error],
        "goal_position_error": goal_position_error.tolist(),
        "update_seconds": [0.01] * T,
        "solver_iterations": [3] * T,
        "theta": [[0.0] * 6] * T,
        "parameter_variance": [[1e-4] * 6] * T,
        "status": ["ok"] * T,
        "true_state": true_state.tolist(),
        "observation": [None if k == 7 else row for k, row in enumerate(observation.tolist())],
        "switch_steps": [SWITCH],
        "dt": 0.1,
        "position_state_indices": [0, 1],
        "goal_position_indices": [0, 1],
        "predicted_trajectories": predictions,
    }


def _check_png(path, size_inches: tuple[float, float]) -> None:
    assert path.is_file()
    assert path.stat().st_size > 10_000
    image = mpimg.imread(path)
    height, width = image.shape[:2]
    assert image.ndim == 3
    assert width / height == pytest.approx(size_inches[0] / size_inches[1], rel=0.02)
    assert width == pytest.approx(size_inches[0] * plotting.DPI, abs=2)
    assert len(np.unique(image.reshape(-1, image.shape[2]), axis=0)) > 20  # not a blank canvas


def test_plot_goal_error(results, tmp_path):
    path = plotting.plot_goal_error(results, tmp_path / "err.png")
    assert path == tmp_path / "err.png"
    _check_png(path, plotting.GOAL_ERROR_SIZE)
    assert len(plt.get_fignums()) == 0


def test_plot_top_view(results, tmp_path):
    path = plotting.plot_top_view(results, str(tmp_path / "sub" / "top.png"))
    _check_png(path, plotting.TOP_VIEW_SIZE)
    assert len(plt.get_fignums()) == 0


def test_save_figures(results, tmp_path):
    paths = plotting.save_figures(results, tmp_path / "out")
    assert [p.name for p in paths] == ["goal_error.png", "top_view.png"]
    _check_png(paths[0], plotting.GOAL_ERROR_SIZE)
    _check_png(paths[1], plotting.TOP_VIEW_SIZE)
    assert len(plt.get_fignums()) == 0


def test_minimal_results_without_optional_keys(results, tmp_path):
    """No predictions, no switches, all errors missing, and a larger state with position [1, 2]."""
    n = 6
    minimal = {
        key: results[key]
        for key in ("scenario", "steps", "goal_estimate", "true_goal", "goal_position_error")
    }
    minimal["goal_error"] = [None] * T
    minimal["true_state"] = [[0.0, k * 0.1, k * 0.2, 0.0, 0.0, 0.0] for k in range(T)]
    minimal["observation"] = minimal["true_state"]
    minimal["switch_steps"] = []
    minimal["dt"] = 0.2
    minimal["position_state_indices"] = [1, 2, 3]
    minimal["goal_position_indices"] = [0, 1]
    assert len(minimal["true_state"][0]) == n
    paths = plotting.save_figures(minimal, tmp_path)
    assert all(p.stat().st_size > 5_000 for p in paths)
    assert len(plt.get_fignums()) == 0


def test_too_few_position_indices_raises_and_closes(results, tmp_path):
    results["position_state_indices"] = [0]
    with pytest.raises(ValueError, match="two position indices"):
        plotting.plot_top_view(results, tmp_path / "top.png")
    assert len(plt.get_fignums()) == 0
