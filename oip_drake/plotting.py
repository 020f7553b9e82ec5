"""Figures of one simulation run, drawn from its results dict (the keys of ``results.json``).

Besides the keys of ``results.json`` the plots read ``true_state``, ``observation``,
``switch_steps``, ``dt``, ``position_state_indices``, ``goal_position_indices`` and, optionally,
``predicted_trajectories`` ({str(step): [[n numbers]...]}). Any value may be ``None`` where the
run produced a non-finite number; such values are drawn as gaps. Figures are made without pyplot
(``matplotlib.figure.Figure``, saved by the Agg renderer), so the module works headless, keeps
no figure alive after saving, and never changes the backend of the user's session (a
notebook's ``plt.show()`` keeps working after the package drew its figures).

Every figure is saved at >= 100 dpi with no text smaller than 8 pt, every axis states its unit,
and every line style drawn has a legend entry.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from oip_drake.outputs import replaced_atomically

DPI = 120
#: The smallest text (legends, annotations), in points at the saved size.
SMALL_FONT = 8.0
#: Units of the squared goal errors: err13 sums the squared errors of all goal entries (for the
#: quadrotor m, m/s, the unitless quaternion and rad/s), err3 those of the position entries.
GOAL_ERROR_UNITS = "sum of squares, mixed units"
POSITION_ERROR_UNITS = "m²"
GOAL_ERROR_SIZE = (7.0, 4.0)
TOP_VIEW_SIZE = (7.0, 6.0)
#: Errors are clipped to this before the log plot, so an exact zero stays visible.
LOG_FLOOR = 1e-16


def _float_array(values: Any, ndim: int) -> np.ndarray:
    """A float array with NaN for ``None``, so missing values become gaps in line plots."""
    if values is None or len(values) == 0:
        return np.empty((0,) * ndim)
    if ndim == 1:
        return np.array([np.nan if v is None else v for v in values], dtype=float)
    return np.array(_rows(values), dtype=float).reshape(len(values), -1)


def _rows(values: Sequence[Any]) -> list[list[float]]:
    """Rows of a 2-D list, a ``None`` row or entry becoming NaN (a ``None`` row takes the width)."""
    width = max((len(row) for row in values if row is not None), default=0)
    return [[np.nan] * width if row is None else [np.nan if v is None else v for v in row] for row in values]


def _steps(results: Mapping[str, Any], count: int) -> np.ndarray:
    """The step index of each entry (``results["steps"]`` when consistent, else 0..count-1)."""
    steps = results.get("steps")
    if steps is not None and len(steps) == count:
        return _float_array(steps, 1)
    return np.arange(count, dtype=float)


def _title(results: Mapping[str, Any]) -> str:
    """The scenario name, or a neutral fallback."""
    scenario = results.get("scenario") or {}
    return str(scenario.get("name", "run")) if isinstance(scenario, Mapping) else "run"


def _dt(results: Mapping[str, Any]) -> float | None:
    """The time step, from the top level or the scenario."""
    dt = results.get("dt")
    if dt is None and isinstance(results.get("scenario"), Mapping):
        dt = results["scenario"].get("dt")
    return None if dt is None else float(dt)


def _step_label(dt: float | None) -> str:
    """The step axis label: steps are counts; with the period known, their length in seconds."""
    return "step k (count)" if dt is None else f"step k (one step = {dt:g} s)"


def _xy(indices: Sequence[int] | None) -> tuple[int, int]:
    """The first two position indices (x, y); (0, 1) when none are given."""
    indices = list(indices) if indices is not None else [0, 1]
    if len(indices) < 2:
        raise ValueError(f"need at least two position indices for a top view, got {indices}")
    return int(indices[0]), int(indices[1])


def _save_png(fig: Figure, path: str | Path, dpi: float) -> Path:
    """Saves ``fig`` as a PNG at ``path`` (its folder created); returns ``path`` as a Path.
    Written to a temporary file that then replaces ``path``, so that a reader (or a second
    writer, e.g. a study's summary redrawn while the study writes its own) never sees half an
    image, and a failed save leaves the previous file."""
    path = Path(path)
    with replaced_atomically(path) as temporary:
        fig.savefig(temporary, dpi=dpi, format="png")
    return path


@contextmanager
def _png_figure(path: str | Path, size: tuple[float, float]) -> Iterator[tuple[Figure, Axes]]:
    """Yields (fig, ax); then adds the legend and saves a PNG at ``path``. The figure is not
    registered with pyplot, so nothing outlives the call, on error too."""
    fig = Figure(figsize=size, layout="constrained")
    ax = fig.subplots()
    yield fig, ax
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=SMALL_FONT)
    _save_png(fig, path, DPI)


def _position_unit(results: Mapping[str, Any]) -> str:
    """The unit of the model's position entries (metres unless the results say otherwise)."""
    return str(results.get("position_unit") or "m")


def _view_name(results: Mapping[str, Any]) -> str:
    """ "top view" for positions in metres, else the plane of the first two position entries."""
    return "top view" if _position_unit(results) == "m" else "plane of the goal's position entries"


def _top_view_axes(ax, title: str, results: Mapping[str, Any] | None = None, **title_style) -> None:
    """Sets ``ax`` up as a top view titled ``title`` (``title_style``: e.g. its font size): equal
    scales, a light grid, axes x and y in metres, or for ``results`` of a model whose positions
    are not in metres (e.g. joint angles), the first two position entries' names and unit."""
    ax.set_aspect("equal", adjustable="datalim")
    unit = "m" if results is None else _position_unit(results)
    names = (results or {}).get("position_names") or []
    if unit == "m" or len(names) < 2:
        names = ["x", "y"]
    ax.set_xlabel(f"{names[0]} ({unit})")
    ax.set_ylabel(f"{names[1]} ({unit})")
    ax.set_title(title, **title_style)
    ax.grid(True, alpha=0.3)


def _plot_xy(ax, points: np.ndarray, fmt: str, x: int = 0, y: int = 1, **style) -> None:
    """Plots column ``y`` against column ``x`` of ``points`` (K, >= 2) on ``ax`` in the format
    ``fmt`` with the line ``style`` (colour, width, label ...)."""
    ax.plot(points[:, x], points[:, y], fmt, **style)


def _draw_goal_track(fig, ax, results: Mapping[str, Any], track: np.ndarray, label: str, size: float):
    """Draws the goal estimate's x-y ``track`` (K, 2) on ``ax``: a faint line, and a marker of area
    ``size`` per step coloured by its step (legend entry ``label``, a colour bar on ``fig``).
    Returns the steps of the track (from ``results``)."""
    steps = _steps(results, track.shape[0])
    _plot_xy(ax, track, "-", color="tab:blue", linewidth=0.7, alpha=0.5, label="estimate track")
    markers = ax.scatter(track[:, 0], track[:, 1], c=steps, cmap="viridis", s=size, zorder=3, label=label)
    fig.colorbar(markers, ax=ax, label="step k of the estimate (count)", shrink=0.8)
    return steps


def _draw_goal_estimate(
    ax, x: float, y: float, label: str, colour: str = "tab:red", size: float = 10, **style
):
    """Draws a goal estimate at (``x``, ``y``) on ``ax`` as a cross of ``colour`` and ``size``
    (legend entry ``label``; ``style``: further line properties, e.g. zorder)."""
    ax.plot(x, y, "X", color=colour, markersize=size, markeredgecolor="k", label=label, **style)


def _draw_true_goal(ax, x: float, y: float, label: str | None, markersize: float = 18, zorder: float = 4):
    """Draws a true goal at (``x``, ``y``) on ``ax`` as a gold star (legend entry ``label``)."""
    ax.plot(x, y, "*", color="gold", markersize=markersize, markeredgecolor="k", zorder=zorder, label=label)


def plot_goal_error(results: Mapping[str, Any], path: str | Path) -> Path:
    """Plots err13 and err3 against the step on a log scale, with the goal switches marked.

    Args:
        results: a results dict (``SimulationResults.to_json_dict()`` or a parsed results.json).
        path: the PNG to write.

    Returns:
        ``path`` as a Path.
    """
    err_full = _float_array(results.get("goal_error"), 1)
    err_position = _float_array(results.get("goal_position_error"), 1)
    count = max(err_full.size, err_position.size)
    steps = _steps(results, count)

    curves = [
        (err_full, f"goal error, all entries ({GOAL_ERROR_UNITS})", "-"),
        (err_position, f"goal position error ({_position_unit(results)}²)", "-."),
    ]
    estimate = _float_array(results.get("goal_estimate"), 2)
    if estimate.size and len(results.get("goal_position_indices") or ()) == estimate.shape[1]:
        curves = curves[1:]  # a goal of position entries only: the two errors are one
    with _png_figure(path, GOAL_ERROR_SIZE) as (_, ax):
        finite = []
        for values, label, style in curves:
            if values.size:
                clipped = np.clip(values, LOG_FLOOR, None)
                ax.plot(steps[: values.size], clipped, style, label=label, linewidth=1.5)
                finite.append(clipped[np.isfinite(clipped)])
        ax.set_yscale("log")
        if not any(f.size for f in finite):
            ax.set_ylim(LOG_FLOOR, 1.0)
        for i, step in enumerate(results.get("switch_steps") or []):
            ax.axvline(
                step, color="0.4", linestyle="--", linewidth=1.0, label="goal switch" if i == 0 else None
            )
        ax.set_xlabel(_step_label(_dt(results)))
        ax.set_ylabel("squared goal error (see legend)")
        ax.set_title(_title(results))
        ax.grid(True, which="major", alpha=0.3)
    return Path(path)


def _goal_segments(true_goal: np.ndarray, steps: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """The distinct true goals in order, each with the step it becomes active."""
    segments: list[tuple[float, np.ndarray]] = []
    for step, goal in zip(steps, true_goal, strict=False):
        if not np.all(np.isfinite(goal)):
            continue
        if not segments or not np.allclose(goal, segments[-1][1]):
            segments.append((step, goal))
    return segments


def plot_top_view(results: Mapping[str, Any], path: str | Path) -> Path:
    """Draws the x-y top view: trajectory, observations, true and estimated goals, predictions.

    ``results`` and ``path`` as for :func:`plot_goal_error`; returns ``path`` as a Path.
    """
    sx, sy = _xy(results.get("position_state_indices"))
    gx, gy = _xy(results.get("goal_position_indices"))
    true_state = _float_array(results.get("true_state"), 2)
    observation = _float_array(results.get("observation"), 2)
    estimate = _float_array(results.get("goal_estimate"), 2)
    true_goal = _float_array(results.get("true_goal"), 2)

    with _png_figure(path, TOP_VIEW_SIZE) as (fig, ax):
        if true_state.size:
            _plot_xy(ax, true_state, "-", sx, sy, color="k", linewidth=1.5, label="true path")
        if observation.size:
            _plot_xy(ax, observation, ".", sx, sy, color="0.45", markersize=3, label="observations")

        predictions = results.get("predicted_trajectories") or {}
        colours = matplotlib.colormaps["tab10"]
        for i, key in enumerate(sorted(predictions, key=lambda k: int(float(k)))):
            predicted = _float_array(predictions[key], 2)
            if predicted.size:
                _plot_xy(ax, predicted, "--", sx, sy, color=colours((i + 2) % 10), linewidth=0.9,
                         label=f"prediction at k = {int(float(key))}")  # fmt: skip

        if estimate.size:
            steps = _draw_goal_track(fig, ax, results, estimate[:, [gx, gy]], "estimated goal", 14)
            finite = np.flatnonzero(np.isfinite(estimate[:, gx]) & np.isfinite(estimate[:, gy]))
            if finite.size:
                last = finite[-1]
                label = f"final estimate (k = {int(steps[last])})"
                _draw_goal_estimate(ax, estimate[last, gx], estimate[last, gy], label, size=11, zorder=5)

        if true_goal.size:
            for i, (step, goal) in enumerate(_goal_segments(true_goal, _steps(results, true_goal.shape[0]))):
                _draw_true_goal(ax, goal[gx], goal[gy], "true goal" if i == 0 else None)
                ax.annotate(
                    f"from k = {int(step)}",
                    (goal[gx], goal[gy]),
                    xytext=(8, 8),
                    textcoords="offset points",
                    fontsize=SMALL_FONT,
                )

        _top_view_axes(ax, f"{_title(results)}: {_view_name(results)}", results)
    return Path(path)


#: The figures of a simulation's output folder (:func:`save_figures`).
SIMULATION_FIGURES = ("goal_error.png", "top_view.png")
#: The figures of a replay's output folder (:func:`save_replay_figures`).
REPLAY_FIGURES = ("replay_top_view.png", "replay_predictions.png", "replay_distance.png")


def save_figures(results: Mapping[str, Any], out_dir: str | Path) -> list[Path]:
    """Writes :data:`SIMULATION_FIGURES` (``goal_error.png``, ``top_view.png``) of ``results``
    into ``out_dir`` (created if needed); returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    goal_error, top_view = SIMULATION_FIGURES
    return [plot_goal_error(results, out_dir / goal_error), plot_top_view(results, out_dir / top_view)]


def remove_stale_figures(out_dir: str | Path, names: Sequence[str]) -> list[Path]:
    """Removes the figures ``names`` from ``out_dir`` where an earlier run left them: a run
    without plots replaces ``results.json``, so they no longer show its results. Returns the
    paths removed."""
    removed = []
    for name in names:
        path = Path(out_dir) / name
        if path.is_file():
            path.unlink()
            removed.append(path)
    return removed


# --- replay of a recording ------------------------------------------------------------------------

PREDICTIONS_SIZE = (13.0, 4.5)


def _ellipse_points(centre: np.ndarray, covariance: np.ndarray, scale: float = 2.0) -> np.ndarray | None:
    """Points (64, 2) of the ``scale``-sigma ellipse of a 2x2 covariance, or None if not finite."""
    if not (np.all(np.isfinite(centre)) and np.all(np.isfinite(covariance))):
        return None
    values, vectors = np.linalg.eigh(0.5 * (covariance + covariance.T))
    angles = np.linspace(0.0, 2.0 * np.pi, 64)
    circle = np.stack([np.cos(angles), np.sin(angles)])
    return (centre[:, None] + vectors @ (scale * np.sqrt(np.clip(values, 0.0, None)))[:, None] * circle).T


def _replay_common(results: Mapping[str, Any]):
    sx, sy = _xy(results.get("position_state_indices"))
    gx, gy = _xy(results.get("goal_position_indices"))
    positions = list(results.get("goal_position_indices") or [0, 1])
    recorded = _float_array(results.get("recorded_path"), 2)
    state = _float_array(results.get("recorded_state"), 2)
    estimate = _float_array(results.get("goal_estimate"), 2)
    covariance = np.array(_float_array(results.get("goal_position_covariance"), 2), dtype=float)
    if covariance.size:
        covariance = covariance.reshape(len(estimate), len(positions), len(positions))[:, :2, :2]
    return sx, sy, gx, gy, recorded, state, estimate, covariance


def _draw_goals(ax, results: Mapping[str, Any], sx: int, sy: int) -> None:
    truth = results.get("true_goal")
    if truth is not None:
        _draw_true_goal(ax, truth[0], truth[1], "true goal", zorder=5)
    last = results.get("last_recorded_position")
    if last is not None and None not in last[:2]:
        ax.plot(last[0], last[1], "s", color="0.3", markersize=7, zorder=4, label="last recorded position")


def plot_replay_top_view(results: Mapping[str, Any], path: str | Path, ellipses: int = 4) -> Path:
    """Top view of a replay: recorded path, goal estimate track, 2-sigma ellipses at ``ellipses`` steps.

    ``results`` is ``ReplayResults.to_json_dict()``; returns ``path`` as a Path.
    """
    sx, sy, gx, gy, recorded, state, estimate, covariance = _replay_common(results)
    with _png_figure(path, TOP_VIEW_SIZE) as (fig, ax):
        if recorded.size:
            _plot_xy(ax, recorded, "-", color="0.6", linewidth=1.0, label="recorded path")
        if state.size:
            _plot_xy(ax, state, ".", sx, sy, color="k", markersize=3, label="resampled samples")
        if estimate.size:
            _draw_goal_track(fig, ax, results, estimate[:, [gx, gy]], "goal estimate", 12)
            if covariance.size:
                chosen = np.unique(np.linspace(1, estimate.shape[0] - 1, ellipses).round().astype(int))
                for i, k in enumerate(chosen):
                    points = _ellipse_points(estimate[k, [gx, gy]], covariance[k])
                    if points is not None:
                        label = "2-sigma ellipse (k = " + ", ".join(map(str, chosen)) + ")"
                        _plot_xy(
                            ax, points, "-", color="tab:red", linewidth=0.9, label=label if i == 0 else None
                        )
        _draw_goals(ax, results, sx, sy)
        source = Path(str(results.get("source", "recording"))).name
        _top_view_axes(ax, f"replay of {source}: {_view_name(results)}", results)
    return Path(path)


def plot_replay_predictions(results: Mapping[str, Any], path: str | Path) -> Path:
    """The predicted trajectory at (up to) three steps, each over the path recorded so far.

    ``results`` is ``ReplayResults.to_json_dict()``; returns ``path`` as a Path.
    """
    sx, sy, gx, gy, recorded, state, estimate, covariance = _replay_common(results)
    predictions = results.get("predicted_trajectories") or {}
    keys = sorted(predictions, key=lambda key: int(float(key)))[:3]
    fig = Figure(figsize=PREDICTIONS_SIZE, layout="constrained")
    axes = fig.subplots(1, max(len(keys), 1), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=False):
        k = int(float(key))
        if recorded.size:
            _plot_xy(ax, recorded, "-", color="0.8", linewidth=1.0, label="recorded path")
        if state.size:
            _plot_xy(ax, state[: k + 1], "-", sx, sy, color="k", linewidth=1.5, label="seen so far")
        predicted = _float_array(predictions[key], 2)
        if predicted.size:
            style = dict(color="tab:green", linewidth=1.2, label="predicted trajectory")
            _plot_xy(ax, predicted, "--", sx, sy, **style)
        if estimate.size and k < estimate.shape[0]:
            _draw_goal_estimate(ax, estimate[k, gx], estimate[k, gy], "goal estimate")
            points = _ellipse_points(estimate[k, [gx, gy]], covariance[k]) if covariance.size else None
            if points is not None:
                _plot_xy(ax, points, "-", color="tab:red", linewidth=0.9, label="2-sigma")
        _draw_goals(ax, results, sx, sy)
        dt = _dt(results)
        _top_view_axes(ax, f"k = {k}" + ("" if dt is None else f" (t = {k * dt:.1f} s)"), results)
    axes[0][0].legend(loc="best", fontsize=SMALL_FONT)
    return _save_png(fig, path, DPI)


def plot_replay_distance(results: Mapping[str, Any], path: str | Path) -> Path:
    """Distance of the goal estimate to the true goal (if known) and to the last recorded position.

    ``results`` is ``ReplayResults.to_json_dict()``; writes ``path`` and returns it as a Path.
    """
    with _png_figure(path, GOAL_ERROR_SIZE) as (_, ax):
        for key, label, style in (
            ("goal_distance", "to the true goal", "-"),
            ("planar_goal_distance", "to the true goal, planar", ":"),
            ("distance_to_last_position", "to the last recorded position", "-."),
        ):
            values = _float_array(results.get(key), 1)
            if values.size:
                ax.plot(_steps(results, values.size), np.clip(values, LOG_FLOOR, None), style, label=label)
        for i, item in enumerate(results.get("skipped_steps") or []):
            ax.axvline(
                item["step"],
                color="tab:red",
                alpha=0.3,
                linewidth=0.8,
                label="skipped update" if i == 0 else None,
            )
        ax.set_yscale("log")
        ax.set_xlabel(_step_label(_dt(results)))
        ax.set_ylabel("distance of the goal estimate (m)")
        ax.grid(True, which="major", alpha=0.3)
    return Path(path)


def save_replay_figures(results: Mapping[str, Any], out_dir: str | Path) -> list[Path]:
    """Writes :data:`REPLAY_FIGURES` (``replay_top_view.png``, ``replay_predictions.png``,
    ``replay_distance.png``) of ``results`` (``ReplayResults.to_json_dict()``) into ``out_dir``;
    returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    top_view, predictions, distance = REPLAY_FIGURES
    return [
        plot_replay_top_view(results, out_dir / top_view),
        plot_replay_predictions(results, out_dir / predictions),
        plot_replay_distance(results, out_dir / distance),
    ]


# --- Monte-Carlo study figures (oip_drake.experiments) --------------------------------------------

STUDY_DPI = 100


@contextmanager
def _png_panels(
    path: str | Path, count: int, ncols: int, panel_size: tuple[float, float]
) -> Iterator[tuple[Figure, list[Axes]]]:
    """Yields (fig, axes) for ``count`` panels in ``ncols`` columns; saves a small PNG."""
    ncols = max(1, min(ncols, count))
    nrows = -(-count // ncols)
    fig = Figure(figsize=(panel_size[0] * ncols, panel_size[1] * nrows), layout="constrained")
    grid = fig.subplots(nrows, ncols, squeeze=False)
    axes = list(grid.ravel())
    for ax in axes[count:]:
        ax.set_visible(False)
    yield fig, axes[:count]
    _save_png(fig, path, STUDY_DPI)


def plot_band_panels(
    panels: Sequence[Mapping[str, Any]],
    path: str | Path,
    ylabel: str,
    ncols: int = 2,
    suptitle: str | None = None,
    dt: float | None = None,
) -> Path:
    """Log-scale panels of per-step statistics with bands.

    Args:
        panels: ``{"title", "series": [{"label", "steps", "center", "low", "high"}...],
            "vlines": [steps]}`` each; the band is drawn between ``low`` and ``high`` (clipped to
            the log floor) and the panel title says what it spans.
        path: the PNG to write.
        ylabel: the y axis label, with its unit.
        ncols: panels per row.
        suptitle: a title over all panels.
        dt: the sample period (s), for the step axis label.

    Returns:
        ``path``. A label has the same colour in every panel, also where another panel has
        more series.
    """
    colours = matplotlib.colormaps["tab10"]
    labels = list(dict.fromkeys(series["label"] for panel in panels for series in panel["series"]))
    with _png_panels(path, len(panels), ncols, (5.0, 3.2)) as (fig, axes):
        for ax, panel in zip(axes, panels, strict=True):
            for series in panel["series"]:
                i = labels.index(series["label"])
                steps = np.asarray(series["steps"], dtype=float)
                centre = np.clip(np.asarray(series["center"], dtype=float), LOG_FLOOR, None)
                ax.plot(steps, centre, color=colours(i), linewidth=1.4, label=series["label"])
                if series.get("low") is not None and series.get("high") is not None:
                    low = np.clip(np.asarray(series["low"], dtype=float), LOG_FLOOR, None)
                    high = np.clip(np.asarray(series["high"], dtype=float), LOG_FLOOR, None)
                    ax.fill_between(steps, low, high, color=colours(i), alpha=0.18, linewidth=0)
            for j, step in enumerate(panel.get("vlines") or []):
                ax.axvline(
                    step, color="0.4", linestyle="--", linewidth=0.9, label="goal switch" if j == 0 else None
                )
            ax.set_yscale("log")
            ax.set_ylim(*_band_limits(panel["series"]))
            if any(series.get("low") is not None for series in panel["series"]):
                ax.fill_between([], [], [], color="0.5", alpha=0.3, linewidth=0, label="band (see title)")
            ax.set_title(panel.get("title", ""), fontsize="medium")
            ax.set_xlabel(_step_label(dt))
            ax.set_ylabel(ylabel)
            ax.grid(True, which="major", alpha=0.3)
            ax.legend(loc="best", fontsize=SMALL_FONT)
        if suptitle:
            fig.suptitle(suptitle)
    return Path(path)


def _band_limits(series: Sequence[Mapping[str, Any]]) -> tuple[float, float]:
    """Log-axis limits from the centre lines (bands below them are cut at 1/100 of their minimum)."""
    centres = [np.asarray(s["center"], dtype=float) for s in series]
    highs = [np.asarray(s.get("high", s["center"]), dtype=float) for s in series]
    positive = np.concatenate([c[np.isfinite(c) & (c > 0)] for c in centres] + [np.empty(0)])
    top = np.concatenate([h[np.isfinite(h)] for h in highs] + [positive, np.empty(0)])
    if positive.size == 0:
        return LOG_FLOOR, 1.0
    return max(float(positive.min()) / 100, LOG_FLOOR), max(float(top.max()) * 2, float(positive.min()) * 10)


def plot_top_view_panels(panels: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """Top views (x-y), one per panel, written to ``path`` (returned as a Path).

    ``panels`` holds ``{"title", "path" (K, 2+), "observations" (K, 2+), "path_until": k,
    "goal": (2+,), "predictions": [(label, (N, 2+))], "estimates": [(label, goal estimate (2+,),
    estimate track (k + 1, 2+))]}`` each.
    """
    colours = {0: "tab:blue", 1: "tab:red", 2: "tab:green", 3: "tab:purple"}
    with _png_panels(path, len(panels), 3, (4.3, 4.0)) as (_, axes):
        for ax, panel in zip(axes, panels, strict=True):
            until = int(panel.get("path_until", len(panel["path"]) - 1))
            route = np.asarray(panel["path"], dtype=float)
            _plot_xy(ax, route, "-", color="0.6", linewidth=0.8, label="true path (all)")
            _plot_xy(ax, route[: until + 1], "-", color="k", linewidth=1.4, label=f"true path to k = {until}")
            observations = np.asarray(panel.get("observations", np.empty((0, 2))), dtype=float)
            if observations.size:
                _plot_xy(
                    ax, observations[: until + 1], ".", color="0.45", markersize=2.5, label="observations"
                )
            for i, (label, predicted) in enumerate(panel.get("predictions", [])):
                predicted = np.asarray(predicted, dtype=float)
                _plot_xy(ax, predicted, "--", color=colours.get(i, "tab:orange"), linewidth=1.2,
                         label=f"{label}: prediction")  # fmt: skip
            for i, (label, estimate, track) in enumerate(panel.get("estimates", [])):
                track = np.asarray(track, dtype=float)
                colour = colours.get(i, "tab:orange")
                _plot_xy(
                    ax, track, ":", color=colour, linewidth=0.8, alpha=0.7, label=f"{label}: estimate track"
                )
                _draw_goal_estimate(ax, estimate[0], estimate[1], f"{label}: goal estimate", colour, zorder=5)
            goal = panel.get("goal")
            if goal is not None:
                _draw_true_goal(ax, goal[0], goal[1], "true goal", markersize=16)
            _top_view_axes(ax, panel.get("title", ""), fontsize="medium")
        axes[0].legend(loc="best", fontsize=SMALL_FONT)
    return Path(path)


def plot_xy_lines(
    x: Sequence[float],
    series: Mapping[str, Sequence[float]],
    path: str | Path,
    xlabel: str,
    ylabel: str,
    title: str = "",
    log: bool = True,
) -> Path:
    """One line with markers per entry of ``series`` (label -> values) against ``x``.

    Writes ``path`` with the axis labels ``xlabel`` and ``ylabel`` (with units), the ``title``,
    and a log y axis when ``log``; returns ``path`` as a Path.
    """
    with _png_panels(path, 1, 1, (5.5, 3.6)) as (_, axes):
        ax = axes[0]
        for label, values in series.items():
            ax.plot(x, np.clip(np.asarray(values, dtype=float), LOG_FLOOR, None), "o-", label=label)
        if log:
            ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize="medium")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="best", fontsize=SMALL_FONT)
    return Path(path)


def plot_timing(
    samples: Mapping[str, np.ndarray],
    per_step: Mapping[str, tuple[np.ndarray, np.ndarray]],
    period: float,
    path: str | Path,
    split: Mapping[str, Mapping[str, float]] | None = None,
) -> Path:
    """Histogram of per-update seconds per method (log x), the median per step against the period,
    and (``split``: {method: {part: mean ms}}) the mean time of each part of an update.

    Args:
        samples: method -> every per-update time (s).
        per_step: method -> (steps, the median time per step (s)).
        period: the sample period (s), drawn as the real-time limit.
        path: the PNG to write.
        split: method -> {part: mean ms}, or None for two panels only.

    Returns:
        ``path`` as a Path.
    """
    colours = matplotlib.colormaps["tab10"]
    with _png_panels(path, 3 if split else 2, 3 if split else 2, (4.6, 3.4)) as (_, axes):
        finite = [np.asarray(v, dtype=float) for v in samples.values() if len(v)]
        low = max(min((v[v > 0].min() for v in finite if np.any(v > 0)), default=1e-3), 1e-5)
        high = max(max((v.max() for v in finite), default=1.0), period) * 1.2
        bins = np.geomspace(low, high, 60)
        for i, (label, values) in enumerate(samples.items()):
            axes[0].hist(np.clip(values, low, None), bins=bins, alpha=0.55, color=colours(i), label=label)
        axes[0].axvline(period, color="k", linestyle="--", linewidth=1.0, label=f"sample period {period:g} s")
        axes[0].set_xscale("log")
        axes[0].set_xlabel("time per update (s)")
        axes[0].set_ylabel("updates (count)")
        axes[0].set_title("per-update time, all updates", fontsize="medium")
        for i, (label, (steps, median)) in enumerate(per_step.items()):
            axes[1].plot(steps, median, color=colours(i), label=label)
        axes[1].axhline(period, color="k", linestyle="--", linewidth=1.0, label=f"sample period {period:g} s")
        axes[1].set_yscale("log")
        axes[1].set_xlabel(_step_label(period))
        axes[1].set_ylabel("median time per update (s)")
        axes[1].set_title("median over trials per step", fontsize="medium")
        if split:
            methods = list(split)
            bottom = np.zeros(len(methods))
            parts = list(next(iter(split.values())))
            for j, part in enumerate(parts):
                values = np.array([split[m][part] for m in methods], dtype=float)
                axes[2].bar(range(len(methods)), values, bottom=bottom, color=colours(j + 3), label=part)
                bottom += values
            axes[2].set_xticks(range(len(methods)), [m.split(" (")[0] for m in methods], fontsize=SMALL_FONT)
            axes[2].set_xlabel("method")
            axes[2].set_ylabel("mean time per update (ms)")
            axes[2].set_title("mean split of an update", fontsize="medium")
        for ax in axes:
            ax.grid(True, which="major", alpha=0.3)
            ax.legend(loc="best", fontsize=SMALL_FONT)
    return Path(path)
