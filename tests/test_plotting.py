"""The figures of a run: files are written, have the expected size and shape, leave no figure open."""

from __future__ import annotations

import math
import os
from pathlib import Path

import matplotlib
import matplotlib.figure
import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import matplotlib.text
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


def test_a_failed_save_leaves_the_previous_figure_and_no_temporary_file(results, tmp_path, monkeypatch):
    path = plotting.plot_goal_error(results, tmp_path / "err.png")
    before = path.read_bytes()
    assert [p.name for p in tmp_path.iterdir()] == ["err.png"]
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # as a plain write, not the temporary's 0600

    def failing_savefig(self, target, **kwargs):
        Path(target).write_bytes(b"half a png")
        raise OSError("disk full")

    monkeypatch.setattr(plotting.Figure, "savefig", failing_savefig)
    with pytest.raises(OSError, match="disk full"):
        plotting.plot_goal_error(results, path)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["err.png"]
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


def test_drawing_keeps_the_users_matplotlib_backend(results, tmp_path):
    """The package draws without pyplot: a session on another backend (a notebook's) keeps it,
    and its own figures stay untouched. Run in a fresh interpreter, which has not yet chosen
    a backend (the tests' conftest picks Agg)."""
    import json
    import subprocess
    import sys

    data = tmp_path / "results.json"
    data.write_text(json.dumps(results))
    script = (
        "import json, sys, matplotlib; matplotlib.use('svg'); import matplotlib.pyplot as plt; "
        "plt.figure(); from oip_drake import plotting; "
        "plotting.save_figures(json.loads(open(sys.argv[1]).read()), sys.argv[2]); "
        "print(matplotlib.get_backend(), plt.get_fignums())"
    )
    env = {key: value for key, value in os.environ.items() if key != "MPLBACKEND"}
    done = subprocess.run(
        [sys.executable, "-c", script, str(data), str(tmp_path / "out")],
        capture_output=True, text=True, env=env, check=True,
    )  # fmt: skip
    assert done.stdout.split() == ["svg", "[1]"], done.stderr
    assert (tmp_path / "out" / "goal_error.png").stat().st_size > 10_000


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


# --- the figure standards: >= 100 dpi, text >= 8 pt, units on every axis, every style in a legend --

#: Axis labels of categories, which have no unit.
CATEGORY_LABELS = {"method"}


def _check_standards(figure, dpi) -> None:
    assert dpi >= 100
    for text in figure.findobj(matplotlib.text.Text):
        if text.get_visible() and text.get_text().strip():
            assert text.get_fontsize() >= 8.0, (text.get_text(), text.get_fontsize())
    legends = [item for ax in figure.axes if (item := ax.get_legend()) is not None]
    labels = {text.get_text() for legend in legends for text in legend.get_texts()}
    for ax in figure.axes:
        if not ax.get_visible():
            continue
        colorbar = hasattr(ax, "_colorbar")
        for label in ([] if colorbar else [ax.get_xlabel()]) + [ax.get_ylabel()]:
            assert label in CATEGORY_LABELS or ("(" in label and label.endswith(")")), label
        styles: dict[tuple, bool] = {}
        for line in ax.get_lines():
            if len(line.get_xdata()) == 0:
                continue
            style = (line.get_linestyle(), line.get_marker(), str(line.get_color()))
            styles[style] = styles.get(style, False) or line.get_label() in labels
        assert all(styles.values()), [style for style, shown in styles.items() if not shown]


@pytest.fixture
def checked(monkeypatch):
    """Checks the standards of every figure saved while the test runs; yields the count."""
    saved = []
    original = matplotlib.figure.Figure.savefig

    def savefig(self, *arguments, **options):
        _check_standards(self, options.get("dpi", 0))
        saved.append(self)
        return original(self, *arguments, **options)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    return saved


def _replay_results() -> dict:
    steps = np.arange(T)
    path = np.column_stack([0.1 * steps, 0.05 * steps, 0.6 + 0 * steps])
    estimate = np.column_stack([2 - np.exp(-0.1 * steps), 1.5 - np.exp(-0.1 * steps), 0.6 + 0 * steps])
    covariance = np.tile(np.diag([0.04, 0.01, 0.01]).reshape(1, -1), (T, 1))
    distance = np.linalg.norm(estimate - [2.0, 1.5, 0.6], axis=1)
    return {
        "source": "flight.csv",
        "dt": 0.1,
        "steps": steps.tolist(),
        "position_state_indices": [0, 1, 2],
        "goal_position_indices": [0, 1, 2],
        "recorded_path": path.tolist(),
        "recorded_state": np.column_stack([path, np.zeros((T, 10))]).tolist(),
        "goal_estimate": estimate.tolist(),
        "goal_position_covariance": covariance.tolist(),
        "true_goal": [2.0, 1.5, 0.6],
        "last_recorded_position": path[-1].tolist(),
        "predicted_trajectories": {
            str(k): np.column_stack([path[k:], np.zeros((T - k, 10))]).tolist() for k in (5, 15, 25)
        },
        "goal_distance": distance.tolist(),
        "planar_goal_distance": distance.tolist(),
        "distance_to_last_position": np.linalg.norm(estimate - path[-1], axis=1).tolist(),
        "skipped_steps": [{"step": 7}, {"step": 8}],
    }


def test_run_and_replay_figures_meet_the_standards(results, checked, tmp_path):
    plotting.save_figures(results, tmp_path)
    plotting.save_replay_figures(_replay_results(), tmp_path)
    assert len(checked) == 5


def test_study_figures_meet_the_standards(checked, tmp_path):
    steps = np.arange(T)
    series = [{"label": name, "steps": steps, "center": np.exp(-0.1 * steps) + shift,
               "low": 0.5 * np.exp(-0.1 * steps), "high": 2 * np.exp(-0.1 * steps) + shift}
              for name, shift in (("shifting horizon", 0.0), ("OCIL", 0.1))]  # fmt: skip
    panels = [{"title": "median, 10-90 % band", "series": series, "vlines": [10, 20]}] * 2
    plotting.plot_band_panels(panels, tmp_path / "band.png", "err13 (mixed units)", dt=0.15)
    route = np.column_stack([0.3 * steps, 0.2 * steps])
    view = {
        "title": "k = 20",
        "path": route,
        "observations": route + 0.01,
        "path_until": 20,
        "goal": (9, 6),
        "predictions": [("shifting", route[20:])],
        "estimates": [("shifting", (8, 6), route[:21])],
    }
    plotting.plot_top_view_panels([view, view], tmp_path / "views.png")
    plotting.plot_xy_lines([10, 20, 30], {"a": [3, 2, 1]}, tmp_path / "xy.png", "Delta (steps)", "err13 (m²)")
    samples = {"shifting": np.full(50, 0.01), "OCIL": np.full(50, 0.05)}
    per_step = {name: (steps, np.full(T, values[0])) for name, values in samples.items()}
    split = {"shifting": {"ocp": 7.0, "pdp": 3.0}, "OCIL": {"ocp": 40.0, "pdp": 4.0}}
    plotting.plot_timing(samples, per_step, 0.15, tmp_path / "timing.png", split)
    assert len(checked) == 4


def test_a_series_keeps_its_colour_in_every_band_panel(tmp_path, monkeypatch):
    """A panel with fewer series (a variant run at one noise level only) must not recolour the rest."""
    import matplotlib.axes

    steps = np.arange(5)

    def line(label):
        return {"label": label, "steps": steps, "center": np.ones(5), "low": None, "high": None}

    panels = [
        {"title": "noise 0", "series": [line("estimated"), line("observed"), line("tight"), line("boost")]},
        {"title": "noise 0.05", "series": [line("estimated"), line("observed"), line("boost")]},
    ]
    colours = []
    original = matplotlib.axes.Axes.plot

    def plot(self, *args, **kwargs):
        colours.append((kwargs.get("label"), kwargs.get("color")))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", plot)
    plotting.plot_band_panels(panels, tmp_path / "band.png", "err13", dt=0.15)
    by_label = {}
    for label, colour in colours:
        by_label.setdefault(label, set()).add(tuple(colour))
    assert all(len(found) == 1 for found in by_label.values())
    assert len({found.pop() for found in by_label.values()}) == 4
