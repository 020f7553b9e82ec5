"""Statistics, tables and figure data of the studies' summaries, from the trial records."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from oip_drake.estimator import STATUS_HORIZON_ENDED

# --- statistics helpers ---------------------------------------------------------------------------


def trial_series(records: Iterable[dict], key: str = "goal_error") -> np.ndarray:
    """The (trials, T) array of the per-step series ``key`` of the trial ``records``, None as NaN."""
    rows = [[np.nan if v is None else v for v in record[key]] for record in records]
    return np.array(rows, dtype=float)


def segment_means(errors: np.ndarray, starts: Sequence[int], length: int) -> np.ndarray:
    """Per trial, the mean of ``errors`` (trials, T) over the segments [s, s + length), s in ``starts``."""
    columns = np.concatenate([np.arange(s, min(s + length, errors.shape[1])) for s in starts])
    return np.nanmean(errors[:, columns], axis=1)


def skipped_updates(records: Iterable[dict]) -> tuple[int, int]:
    """(skipped updates, updates attempted) over records; step 0 makes no update, nor does a step
    past the horizon."""
    skipped = attempted = 0
    for record in records:
        for status in record["status"][1:]:
            if status == STATUS_HORIZON_ENDED:
                continue
            attempted += 1
            skipped += status.startswith("skipped")
    return skipped, attempted


def non_finite_trials(records: Iterable[dict]) -> int:
    """How many of the trial ``records`` have a non-finite (None) goal error at some step."""
    return sum(any(v is None for v in record["goal_error"]) for record in records)


def fmt(value: float) -> str:
    """``value`` as a table cell: 3 significant digits, or 3 in scientific notation when it is
    1000 or more or below 0.01 in magnitude; "n/a" for None or a non-finite value."""
    if value is None or not np.isfinite(value):
        return "n/a"
    if value == 0:
        return "0"
    magnitude = abs(value)
    if magnitude >= 1000 or magnitude < 0.01:
        return f"{value:.2e}"
    return f"{value:.3g}"


def band(errors: np.ndarray, low: float = 10, high: float = 90) -> tuple[np.ndarray, ...]:
    """Per step, the median and the ``low`` and ``high`` percentiles of ``errors`` (trials, T)
    over the trials, ignoring NaN."""
    return (
        np.nanmedian(errors, axis=0),
        np.nanpercentile(errors, low, axis=0),
        np.nanpercentile(errors, high, axis=0),
    )


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub-flavoured Markdown table of ``headers`` and ``rows``."""
    lines = ["| " + " | ".join(str(h) for h in headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


@dataclass
class Summary:
    """An experiment's summary.

    Args:
        tables: (title, headers, rows) each.
        notes: sentences written under the tables.
        numbers: the headline numbers (summary.json).
        figures: the figure files written.
    """

    tables: list[tuple[str, list[str], list[list[Any]]]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    numbers: dict[str, Any] = field(default_factory=dict)
    figures: list[Path] = field(default_factory=list)


def top_view_panel(title: str, runs: dict[str, dict], step: int | None) -> dict:
    """A top-view panel titled ``title``: the agent's path, observations, each run's prediction and
    estimate at ``step`` (None: the last snapshot), and the true goal in force then.

    Args:
        title: the panel's title.
        runs: label -> a trial record with a ``trajectory`` (the first gives the path).
        step: the step shown, or None for the last snapshot.
    """
    first = next(iter(runs.values()))["trajectory"]
    true_state = np.array(none_to_nan(first["true_state"]))
    true_goal = np.array(none_to_nan(first["true_goal"]))
    panel = {"title": title, "path": true_state, "observations": np.array(none_to_nan(first["observation"]))}
    predictions, estimates = [], []
    for label, record in runs.items():
        trajectory = record["trajectory"]
        keys = sorted(trajectory["predicted"], key=int)
        key = keys[-1] if step is None else str(step)
        if key in trajectory["predicted"]:
            predictions.append((label, np.array(none_to_nan(trajectory["predicted"][key]))))
        estimate = np.array(none_to_nan(trajectory["goal_estimate"]))
        estimates.append((label, estimate[int(key)], estimate[: int(key) + 1]))
    k = int(key)
    panel.update(predictions=predictions, estimates=estimates, goal=true_goal[k], step=k, path_until=k)
    return panel


def none_to_nan(rows: Any) -> Any:
    """Nested lists ``rows`` (a trial record's JSON) with None as NaN."""
    if isinstance(rows, list):
        return [none_to_nan(v) for v in rows]
    return np.nan if rows is None else rows


def method_label(method: str) -> str:
    """The label of a study's ``method`` ("shifting", "ocil", "ocil-x0") in tables and legends."""
    labels = {
        "shifting": "shifting horizon T_m=10",
        "ocil": "OCIL (full horizon)",
        "ocil-x0": "OCIL, true x_0 given",
    }
    return labels.get(method, method)
