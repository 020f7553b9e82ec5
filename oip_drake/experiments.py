"""Monte-Carlo studies of the paper: the parallel runner and the experiments.

A study runs ``trials`` random cases of every *setting* of an experiment (a noise level, a
method, a switch interval ...). Each task (setting, trial index) is one simulation through the
Drake diagram (:func:`oip_drake.diagrams.simulate`). The trials of a setting share one structure,
so each process builds that diagram once and gives every trial a fresh Context with the trial's
parameters (:func:`trial_diagram`); the results equal those of a diagram built per trial, bit for
bit. Its scenario is a pure function of
(experiment, setting, trial index, base seed, quick), so any trial can be rebuilt and re-run
alone, and the stored scenario dict of each trial file is checked against it on ``resume``.
Within one trial index every setting shares the same random case (goal, start velocity, initial
guess and noise seeds), so methods are compared on identical noise and initial guesses.

The runner (:func:`run_study`) submits the tasks to any :class:`concurrent.futures.Executor`
(default: a process pool of ``os.cpu_count()`` spawned workers, one BLAS thread each), writes
each finished trial atomically to ``OUT/trials/<setting>/<index>.json``, prints a progress line
on stderr, and at the end writes the experiment's figures and summary table (``summary.json``,
``summary.md``) into ``OUT``. Serial and parallel runs give identical trial files apart from
their ``timing`` entries (wall-clock measurements).
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import json
import math
import multiprocessing
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from oip_drake.scenarios import Scenario

if TYPE_CHECKING:
    from oip_drake.diagrams import SimulationResults

#: The experiments, in the order of the README.
EXPERIMENT_NAMES = ("noise", "two-switches", "three-switches", "switch-interval", "memory", "timing")

#: The estimator's sample period (s), against which the update times are compared.
SAMPLE_PERIOD = 0.15

#: T_m of the shifting horizon in every study.
SHIFTING_MEMORY = 10

_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


# --- seeds and random cases -----------------------------------------------------------------------


@dataclass(frozen=True)
class TrialSpec:
    """One task of a study: the ``index``-th random case of ``setting``.

    Args:
        experiment: the study's name (see :func:`get_experiment`).
        setting: one of the study's settings (a method, a noise level, ...).
        index: the trial index.
        base_seed: the study's base seed; the case's random draws derive from (base_seed, index).
        quick: a scaled-down case (shorter horizons), for tests.
    """

    experiment: str
    setting: str
    index: int
    base_seed: int
    quick: bool = False

    @property
    def relative_path(self) -> str:
        """Where the trial's record is kept, relative to the study's folder."""
        return f"trials/{self.setting}/{self.index:04d}.json"


def case_seeds(base_seed: int, index: int) -> tuple[int, int, np.random.Generator]:
    """(noise seed, initial-guess seed, generator of the case's random draws) of trial ``index``.

    All derive from ``numpy.random.SeedSequence([base_seed, index])``: the same for every setting
    and experiment, independent between trials.
    """
    sequence = np.random.SeedSequence([base_seed, index])
    noise_seed, guess_seed = (int(v) for v in sequence.generate_state(2))
    return noise_seed, guess_seed, np.random.default_rng(sequence.spawn(1)[0])


def _hover_with_velocity(velocity: Sequence[float]) -> list[float]:
    state = [0.0] * 13
    state[3:6] = [float(v) for v in velocity]
    state[6] = 1.0
    return state


def _filter(P0: float, goal_factor: float, R: float) -> dict:
    return {"P0": P0, "P0_goal_position": P0 * goal_factor, "R": R, "Q": 0.0, "floor": 1e-8}


#: The reference code's filter settings per noise level of its fixed-goal study (kept for
#: reproductions; the study itself uses :func:`noise_filter`).
REFERENCE_NOISE_FILTERS: dict[str, dict] = {
    "normal-0": _filter(1e-7, 1e3, 1e-9),
    "normal-0.2": _filter(0.01, 1e3, 0.2),
    "normal-0.5": {"P0": 0.0, "P0_goal_position": 10.0, "R": 0.5, "Q": 0.0, "floor": 1e-8},
    "uniform-0.1": _filter(1e-8, 1e4, 1e-7),
    "uniform-0.5": _filter(1e-9, 1e4, 1e-7),
    "uniform-1.0": _filter(1e-11, 1e5, 1e-7),
}

#: Noise levels of the fixed-goal study: (kind, level); uniform noise of level a is on [-a, a].
NOISE_LEVELS: dict[str, tuple[str, float]] = {
    "normal-0": ("normal", 0.0),
    "normal-0.2": ("normal", 0.2),
    "normal-0.5": ("normal", 0.5),
    "uniform-0.1": ("uniform", 0.1),
    "uniform-0.5": ("uniform", 0.5),
    "uniform-1.0": ("uniform", 1.0),
}
NOISE_METHODS = ("ocil", "shifting")


def noise_filter(kind: str, level: float) -> dict:
    """The study's filter at a noise ``kind`` and level: R the true noise variance (level^2 for normal noise,
    level^2 / 3 for uniform noise on [-level, level]), P0 = 1e-4 on the parameters and weights
    and 10 on the goal position (FilterSettings.from_noise's defaults); noise 0 keeps the
    reference code's settings (R = 1e-9). Measured on single trials: P0 = 0.01 or 1e-3 on the
    non-goal entries lets the filter drive the thrust weight or the arm length towards the
    floor, after which the OCP has no minimum and 30-100 % of the updates are skipped."""
    if level == 0:
        return dict(REFERENCE_NOISE_FILTERS["normal-0"])
    variance = level**2 if kind == "normal" else level**2 / 3
    return {"P0": 1e-4, "P0_goal_position": 10.0, "R": variance, "Q": 0.0, "floor": 1e-8}


#: The switching studies: noise 0 with the filter of the reference scenarios, +-25 % guesses.
SWITCHING_FILTER = _filter(1e-7, 1e3, 1e-7)
RELATIVE_SPREAD = 0.25


def _switching_scenario(
    name: str, horizon: int, memory: int | None, schedule: Sequence, guess_seed: int
) -> Scenario:
    """A switching-study scenario: noise 0, the switching-run filter, +-25 % non-goal guesses."""
    return Scenario(
        name=name,
        horizon=horizon,
        memory=memory,
        goal_schedule=[{"step": step, "goal": list(goal)} for step, goal in schedule],
        noise={"kind": "normal", "sigma": 0.0, "seed": 0},
        initial_guess={"relative_spread": RELATIVE_SPREAD, "seed": guess_seed},
        filter=SWITCHING_FILTER,
    )


def _method_memory(method: str) -> int | None:
    return None if method == "ocil" else SHIFTING_MEMORY


def _scaled(step: int, quick: bool, factor: float = 0.25) -> int:
    return max(1, round(step * factor)) if quick else step


# --- compact per-trial records --------------------------------------------------------------------


def _plain(array: Any) -> Any:
    """Nested lists of floats with non-finite numbers as None (plain JSON)."""
    array = np.asarray(array, dtype=float)
    if array.ndim == 0:
        return float(array) if np.isfinite(array) else None
    if array.ndim == 1:
        return [float(v) if np.isfinite(v) else None for v in array]
    return [_plain(row) for row in array]


def compact_record(spec: TrialSpec, results: SimulationResults, trajectory: bool) -> dict:
    """What the summaries need of the simulation ``results`` of trial ``spec`` (not the whole
    ``results.json``); with ``trajectory`` also the paths the top-view figures draw."""
    model = results.scenario.model_instance()
    positions = list(model.position_state_indices)
    goal_positions = list(model.goal_position_indices)
    record = {
        "experiment": spec.experiment,
        "setting": spec.setting,
        "index": spec.index,
        "base_seed": spec.base_seed,
        "quick": spec.quick,
        "scenario": results.scenario.to_dict(),
        "switch_steps": [step for step, _ in results.scenario.goal_schedule[1:]],
        "goal_error": _plain(results.goal_error),
        "goal_position_error": _plain(results.goal_position_error),
        "final_goal_estimate": _plain(results.goal_estimate[-1]),
        "status": list(results.status),
    }
    if trajectory:
        record["trajectory"] = {
            "true_state": _plain(results.true_state[:, positions]),
            "observation": _plain(results.observation[:, positions]),
            "goal_estimate": _plain(results.goal_estimate[:, goal_positions]),
            "true_goal": _plain(results.true_goal[:, goal_positions]),
            "predicted": {
                str(k): _plain(v[:, positions]) for k, v in sorted(results.predicted_trajectories.items())
            },
        }
    record["timing"] = {
        "update_seconds": _plain(results.update_seconds),
        **{name: _plain(values) for name, values in results.timings.items()},
    }
    return record


#: This process's built diagrams, by :func:`oip_drake.diagrams.structure_key` of their scenario.
_DIAGRAMS: dict[tuple, Any] = {}


def trial_diagram(scenario: Scenario):
    """The simulation diagram for ``scenario``'s structure, built once per process.

    Returns the :class:`~oip_drake.diagrams.SimulationDiagram`; a trial simulates it on a fresh
    Context that carries the trial's own parameters.
    """
    from oip_drake.diagrams import build_intention_prediction_diagram, structure_key
    from oip_drake.estimator import ESTIMATOR_SOLVER_OPTIONS

    key = structure_key(scenario)
    handles = _DIAGRAMS.get(key)
    if handles is None:
        handles = build_intention_prediction_diagram(scenario, solver_options=ESTIMATOR_SOLVER_OPTIONS)
        _DIAGRAMS[key] = handles
    return handles


def built_diagrams() -> int:
    """How many simulation diagrams this process has built for trials."""
    return len(_DIAGRAMS)


def run_trial(spec: TrialSpec, reuse_diagram: bool = True) -> dict:
    """Builds the scenario of trial ``spec``, simulates it through the Drake diagram, returns its record.

    With ``reuse_diagram`` (the default) the diagram of the trial's setting is built once per
    process (:func:`trial_diagram`); without it, a diagram is built for this trial alone.
    """
    from oip_drake.diagrams import simulate
    from oip_drake.estimator import ESTIMATOR_SOLVER_OPTIONS

    experiment = get_experiment(spec.experiment)
    start = time.perf_counter()
    scenario = experiment.scenario(spec)
    keep = spec.index < experiment.trajectory_trials
    snapshots = experiment.snapshot_steps(scenario) if keep else ()
    if reuse_diagram:
        results = simulate(scenario, snapshot_steps=snapshots, handles=trial_diagram(scenario))
    else:
        results = simulate(scenario, snapshot_steps=snapshots, solver_options=ESTIMATOR_SOLVER_OPTIONS)
    record = compact_record(spec, results, trajectory=keep)
    record["timing"]["wall_seconds"] = time.perf_counter() - start
    return record


def deterministic_part(record: dict) -> dict:
    """The record without its wall-clock ``timing`` entry (equal across serial and parallel runs)."""
    return {key: value for key, value in record.items() if key != "timing"}


# --- statistics helpers ---------------------------------------------------------------------------


def _series(records: Iterable[dict], key: str = "goal_error") -> np.ndarray:
    """(trials, T) array of a per-step series, None as NaN."""
    rows = [[np.nan if v is None else v for v in record[key]] for record in records]
    return np.array(rows, dtype=float)


def _segment_means(errors: np.ndarray, starts: Sequence[int], length: int) -> np.ndarray:
    """Per trial, the mean over the segments [s, s + length) of ``errors`` (trials, T)."""
    columns = np.concatenate([np.arange(s, min(s + length, errors.shape[1])) for s in starts])
    return np.nanmean(errors[:, columns], axis=1)


def _skipped(records: Iterable[dict]) -> tuple[int, int]:
    """(skipped updates, updates attempted) over records; step 0 makes no update."""
    skipped = attempted = 0
    for record in records:
        for status in record["status"][1:]:
            if status == "horizon-ended":
                continue
            attempted += 1
            skipped += status.startswith("skipped")
    return skipped, attempted


def _non_finite_trials(records: Iterable[dict]) -> int:
    return sum(any(v is None for v in record["goal_error"]) for record in records)


def _fmt(value: float) -> str:
    if value is None or not np.isfinite(value):
        return "n/a"
    if value == 0:
        return "0"
    magnitude = abs(value)
    if magnitude >= 1000 or magnitude < 0.01:
        return f"{value:.2e}"
    return f"{value:.3g}"


def _band(errors: np.ndarray, low: float = 10, high: float = 90) -> tuple[np.ndarray, ...]:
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


# --- experiments ----------------------------------------------------------------------------------


class Experiment:
    """An experiment: its settings, the scenario of each trial, and its summary."""

    name: str = ""
    description: str = ""
    #: Trials with index below this keep their trajectories (for the top-view figures).
    trajectory_trials: int = 1

    def settings(self, quick: bool) -> tuple[str, ...]:
        """The study's settings (the ``quick`` variant for tests may have fewer)."""
        raise NotImplementedError

    def scenario(self, spec: TrialSpec) -> Scenario:
        """The scenario of trial ``spec``: a pure function of the spec."""
        raise NotImplementedError

    def snapshot_steps(self, scenario: Scenario) -> tuple[int, ...]:
        """The steps of ``scenario`` whose predicted trajectories the figures draw."""
        return (scenario.horizon - 1,)

    def summarize(self, records: dict[str, list[dict]], out_dir: Path, quick: bool) -> Summary:
        """Tables, notes and figures (written into ``out_dir``) from the trial ``records`` of
        each setting; ``quick`` marks a scaled-down study."""
        raise NotImplementedError


class NoiseExperiment(Experiment):
    """The fixed-goal study: final goal error against the observation noise level."""

    name = "noise"
    description = (
        "fixed goal, T = 80, random goals and start velocities, +-25 % non-goal guesses, OCIL (full "
        "horizon) and the shifting horizon T_m = 10, six noise levels, R = the true noise variance"
    )

    def settings(self, quick: bool) -> tuple[str, ...]:
        return tuple(f"{level}/{method}" for level in NOISE_LEVELS for method in NOISE_METHODS)

    def scenario(self, spec: TrialSpec) -> Scenario:
        noise_seed, guess_seed, rng = case_seeds(spec.base_seed, spec.index)
        angle = rng.uniform(-math.pi, math.pi)
        goal = [
            10 * math.cos(angle) + rng.uniform(-1, 1),
            10 * math.sin(angle) + rng.uniform(-1, 1),
            rng.uniform(0, 2),
        ]
        velocity = rng.uniform(-1, 1, 3)
        level, method = spec.setting.split("/")
        kind, sigma = NOISE_LEVELS[level]
        return Scenario(
            name=f"noise-{level}-{method}",
            horizon=20 if spec.quick else 80,
            memory=_method_memory(method),
            initial_state=_hover_with_velocity(velocity),
            goal_schedule=[{"step": 0, "goal": goal}],
            noise={"kind": kind, "sigma": sigma, "seed": noise_seed},
            initial_guess={"relative_spread": RELATIVE_SPREAD, "seed": guess_seed},
            filter=noise_filter(kind, sigma),
        )

    def snapshot_steps(self, scenario: Scenario) -> tuple[int, ...]:
        T = scenario.horizon
        return (T // 4, T // 2, T - 1)

    def summarize(self, records: dict[str, list[dict]], out_dir: Path, quick: bool) -> Summary:
        from oip_drake import plotting

        summary = Summary()
        rows, panels = [], {}
        checkpoints = (5, 10, 19) if quick else (10, 40, 79)
        for setting, trials in records.items():
            level, method = setting.split("/")
            errors = _series(trials)
            position = _series(trials, "goal_position_error")
            skipped, attempted = _skipped(trials)
            medians = [float(np.nanmedian(position[:, k])) for k in checkpoints]
            rows.append([
                level, method, len(trials), _fmt(np.nanmedian(errors[:, -1])),
                _fmt(np.nanmedian(position[:, -1])), *(_fmt(v) for v in medians),
                f"{100 * skipped / max(attempted, 1):.2f} %", _non_finite_trials(trials),
            ])  # fmt: skip
            mean, std = np.nanmean(errors, axis=0), np.nanstd(errors, axis=0)
            panels.setdefault(level, {"title": level.replace("-", " "), "series": []})["series"].append(
                {"label": f"{_label(method)}: mean err13, band +-3 std", "steps": np.arange(errors.shape[1]),
                 "center": mean, "low": mean - 3 * std, "high": mean + 3 * std}
            )  # fmt: skip
            summary.numbers[setting] = {
                "final_err3_median": float(np.nanmedian(position[:, -1])),
                "final_err13_median": float(np.nanmedian(errors[:, -1])),
                "final_err13_mean": float(np.nanmean(errors[:, -1])),
                "err3_median_at": {str(k): v for k, v in zip(checkpoints, medians, strict=True)},
                "skipped_fraction": skipped / max(attempted, 1),
                "nan_trials": _non_finite_trials(trials),
                "trials": len(trials),
            }
        summary.tables.append((
            "Goal error after the update at k (err13; err3 = position entries only), medians over trials",
            ["noise", "method", "trials", "final err13", "final err3",
             *(f"err3 at k = {k}" for k in checkpoints), "skipped updates", "trials with NaN"],
            rows,
        ))  # fmt: skip
        summary.figures.append(
            plotting.plot_band_panels(
                list(panels.values()), out_dir / "noise_err13.png",
                ylabel=f"err13, mean ({plotting.GOAL_ERROR_UNITS})", ncols=3, dt=SAMPLE_PERIOD,
                suptitle="Fixed goal: goal error over time per noise level (mean, +-3 std)",
            )
        )  # fmt: skip
        trajectory = next((r for r in records.get("normal-0.5/shifting", []) if "trajectory" in r), None)
        if trajectory is not None:
            summary.figures.append(
                plotting.plot_top_view_panels(
                    [
                        _top_view_panel(
                            "normal 0.5, shifting horizon, trial 0", {"shifting": trajectory}, None
                        )
                    ],
                    out_dir / "noise_trajectory.png",
                )
            )
        summary.notes.append(
            "Uniform noise of level a is uniform on [-a, a]; normal noise of level s has standard "
            "deviation s; noise is added to all 13 observed state entries. The estimator estimates "
            "the window's start state jointly with theta (start_state = estimated)."
        )
        return summary


def _top_view_panel(title: str, runs: dict[str, dict], step: int | None) -> dict:
    """A top-view panel: the agent's path, observations, each run's prediction and estimate at ``step``
    (None: the last snapshot), and the true goal in force then."""
    first = next(iter(runs.values()))["trajectory"]
    true_state = np.array(_none_to_nan(first["true_state"]))
    true_goal = np.array(_none_to_nan(first["true_goal"]))
    panel = {"title": title, "path": true_state, "observations": np.array(_none_to_nan(first["observation"]))}
    predictions, estimates = [], []
    for label, record in runs.items():
        trajectory = record["trajectory"]
        keys = sorted(trajectory["predicted"], key=int)
        key = keys[-1] if step is None else str(step)
        if key in trajectory["predicted"]:
            predictions.append((label, np.array(_none_to_nan(trajectory["predicted"][key]))))
        estimate = np.array(_none_to_nan(trajectory["goal_estimate"]))
        estimates.append((label, estimate[int(key)], estimate[: int(key) + 1]))
    k = int(key)
    panel.update(predictions=predictions, estimates=estimates, goal=true_goal[k], step=k, path_until=k)
    return panel


def _none_to_nan(rows: Any) -> Any:
    if isinstance(rows, list):
        return [_none_to_nan(v) for v in rows]
    return np.nan if rows is None else rows


class SwitchingExperiment(Experiment):
    """A fixed goal schedule, shifting horizon (T_m = 10) against OCIL on identical cases."""

    schedule: tuple[tuple[int, tuple[float, float, float]], ...] = ()
    horizon = 120
    reference: ClassVar[dict[str, dict[int, float]]] = {}
    table_steps: tuple[int, ...] = ()

    def _schedule(self, quick: bool) -> list[tuple[int, tuple[float, ...]]]:
        return [(_scaled(step, quick) if step else 0, goal) for step, goal in self.schedule]

    def _horizon(self, quick: bool) -> int:
        return _scaled(self.horizon, quick)

    def settings(self, quick: bool) -> tuple[str, ...]:
        return ("shifting", "ocil")

    def scenario(self, spec: TrialSpec) -> Scenario:
        _, guess_seed, _ = case_seeds(spec.base_seed, spec.index)
        return _switching_scenario(
            f"{self.name}-{spec.setting}", self._horizon(spec.quick), _method_memory(spec.setting),
            self._schedule(spec.quick), guess_seed,
        )  # fmt: skip

    def snapshot_steps(self, scenario: Scenario) -> tuple[int, ...]:
        switches = [step for step, _ in scenario.goal_schedule[1:]]
        T = scenario.horizon
        after = min(switches[0] + (switches[1] - switches[0]) * 2 // 3 if len(switches) > 1 else T - 1, T - 1)
        return tuple(sorted({switches[0] - 1, after, T - 1}))

    def summarize(self, records: dict[str, list[dict]], out_dir: Path, quick: bool) -> Summary:
        from oip_drake import plotting

        summary = Summary()
        T = self._horizon(quick)
        switches = [step for step, _ in self._schedule(quick)[1:]]
        table_steps = [_scaled(k, quick) if k != self.horizon - 1 else T - 1 for k in self.table_steps]
        rows, series = [], []
        after = {}
        for method, trials in records.items():
            errors = _series(trials)
            after[method] = _segment_means(errors, [switches[0]], T - switches[0])
            skipped, attempted = _skipped(trials)
            rows.append(
                [f"ours, {_label(method)} (mean of {len(trials)})"]
                + [_fmt(np.nanmean(errors[:, k])) for k in table_steps]
                + [_fmt(np.nanmean(after[method])), _fmt(np.nanmedian(after[method])),
                   f"{100 * skipped / max(attempted, 1):.1f} %", _non_finite_trials(trials)]
            )  # fmt: skip
            center, low, high = _band(errors)
            series.append({"label": _label(method), "steps": np.arange(T), "center": center,
                           "low": low, "high": high})  # fmt: skip
        if not quick:
            for method, values in self.reference.items():
                rows.append(
                    [f"reference code, {_label(method)} (1 run, exact guess)"]
                    + [_fmt(values.get(k, np.nan)) for k in table_steps] + ["", "", "", ""]
                )  # fmt: skip
        wins = float(np.mean(after["shifting"] < after["ocil"])) if len(after) == 2 else float("nan")
        summary.numbers = {
            "after_switch_mean": {m: float(np.nanmean(v)) for m, v in after.items()},
            "after_switch_median": {m: float(np.nanmedian(v)) for m, v in after.items()},
            "shifting_better_fraction": wins,
        }
        summary.tables.append((
            f"err13 after the update at k (mean over trials); 'after switches' = per-trial mean of err13 "
            f"over k = {switches[0]} .. {T - 1}, then mean / median over trials",
            ["run"] + [f"k={k}" for k in table_steps]
            + ["after switches, mean", "after switches, median", "skipped updates", "trials with NaN"],
            rows,
        ))  # fmt: skip
        summary.notes.append(
            f"Shifting horizon has the lower after-switch error in {100 * wins:.0f} % of the trials."
        )
        if set(records) == {"shifting", "ocil"}:
            summary.tables.append(self._segment_table(records, switches, T, summary.numbers))
        figure_name = self.name.replace("-", "_")
        summary.figures.append(
            plotting.plot_band_panels(
                [{"title": f"{self.name}: err13 (median, 10-90 % band)", "series": series,
                  "vlines": switches}],
                out_dir / f"{figure_name}_err13.png", ylabel=f"err13 ({plotting.GOAL_ERROR_UNITS})", ncols=1,
                dt=SAMPLE_PERIOD,
            )
        )  # fmt: skip
        with_trajectory = {m: next((r for r in t if "trajectory" in r), None) for m, t in records.items()}
        if all(with_trajectory.values()):
            steps = self.snapshot_steps(self.scenario(TrialSpec(self.name, "shifting", 0, 0, quick)))
            panels = [_top_view_panel(f"k = {k}", with_trajectory, k) for k in steps]
            summary.figures.append(
                plotting.plot_top_view_panels(panels, out_dir / f"{figure_name}_top_views.png")
            )
        return summary

    @staticmethod
    def _segment_table(records: dict[str, list[dict]], switches: list[int], T: int, numbers: dict) -> tuple:
        """Per goal segment after a switch: the per-trial mean err13 over the segment, both methods."""
        rows = []
        ends = [*switches[1:], T]
        errors = {method: _series(trials) for method, trials in records.items()}
        for start, end in zip(switches, ends, strict=True):
            means = {m: _segment_means(e, [start], end - start) for m, e in errors.items()}
            wins = float(np.mean(means["shifting"] < means["ocil"]))
            rows.append([
                f"switch at {start} (k = {start} .. {end - 1})",
                _fmt(np.nanmean(means["shifting"])), _fmt(np.nanmean(means["ocil"])),
                _fmt(np.nanmedian(means["shifting"])), _fmt(np.nanmedian(means["ocil"])),
                f"{100 * wins:.0f} %",
            ])  # fmt: skip
            numbers[f"segment_{start}"] = {
                "shifting": float(np.nanmean(means["shifting"])),
                "ocil": float(np.nanmean(means["ocil"])),
                "shifting_better_fraction": wins,
            }
        return (
            "Per goal segment: per-trial mean of err13 over the segment after each switch, then mean / "
            "median over trials",
            ["segment", "shifting mean", "OCIL mean", "shifting median", "OCIL median", "shifting better"],
            rows,
        )


def _label(method: str) -> str:
    return {"shifting": "shifting horizon T_m=10", "ocil": "OCIL (full horizon)"}.get(method, method)


class TwoSwitchesExperiment(SwitchingExperiment):
    """The R4 schedule from random guesses: shifting horizon against OCIL."""

    name = "two-switches"
    description = "R4 schedule (T = 120, switches at 50 and 80), shifting horizon vs OCIL, +-25 % guesses"
    schedule = ((0, (2.0, 10.0, 1.0)), (50, (10.0, 8.0, 1.0)), (80, (0.0, 5.0, 1.0)))
    table_steps = (49, 79, 100, 119)
    reference: ClassVar[dict[str, dict[int, float]]] = {
        "shifting": {49: 0.80, 79: 1.62, 100: 4.27, 119: 0.54},
        "ocil": {49: 5.98, 79: 6.61, 100: 36.7, 119: 5.08},
    }


class ThreeSwitchesExperiment(SwitchingExperiment):
    """Three goal switches: shifting horizon against OCIL."""

    name = "three-switches"
    description = "goal (-4,4,1) -> (3,2,1) at 50 -> (4,5,1) at 80 -> (0,5,1) at 100, T = 120, both methods"
    schedule = ((0, (-4.0, 4.0, 1.0)), (50, (3.0, 2.0, 1.0)), (80, (4.0, 5.0, 1.0)), (100, (0.0, 5.0, 1.0)))
    table_steps = (49, 79, 99, 119)


#: Switch intervals of the switch-interval study (steps), its horizon and first switch.
SWITCH_INTERVALS = (10, 20, 30, 40, 50, 60)
SWITCH_INTERVAL_HORIZON = 80
FIRST_SWITCH = 20
SWITCH_DISTANCE = 5.0


def switch_steps(delta: int, horizon: int, first: int = FIRST_SWITCH) -> list[int]:
    """Switches at first, first + delta, ... while a whole interval of ``delta`` steps follows
    each within ``horizon`` steps."""
    return list(range(first, horizon - delta + 1, delta))


def relative_goal_schedule(
    scenario: Scenario, steps: Sequence[int], rng: np.random.Generator, distance: float = SWITCH_DISTANCE
) -> list[tuple[int, tuple[float, float, float]]]:
    """Goals at horizontal ``distance`` from the agent's position at step 0 and at each of ``steps``,
    in a uniformly random direction (drawn from ``rng``), at height 1; the agent of ``scenario`` is
    simulated with its own planner to find those positions.

    The agent is simulated as the diagram's agent behaves (:func:`oip_drake.agent.plan`'s OCP with
    the agent's tolerances, here warm-started from the previous plan): it plans at step 0 and
    re-plans at each switch from its state then, over the remaining horizon; the next goal is
    drawn from its position at that switch.
    """
    from oip_drake.agent import AGENT_SOLVER_OPTIONS
    from oip_drake.ocp import NewtonOCPSolver

    model = scenario.model_instance()
    theta = scenario.true_theta_array(model)
    solver = NewtonOCPSolver(model, scenario.dt, AGENT_SOLVER_OPTIONS)
    state = scenario.initial_state_array(model)
    positions = list(model.position_state_indices)
    switches = sorted(set(steps))
    schedule: list[tuple[int, tuple[float, float, float]]] = []
    controls = None
    for k in range(scenario.horizon):
        if k == 0 or k in switches:
            angle = rng.uniform(-math.pi, math.pi)
            x, y = state[positions[0]], state[positions[1]]
            goal = (float(x + distance * math.cos(angle)), float(y + distance * math.sin(angle)), 1.0)
            schedule.append((k, goal))
            if k >= (switches[-1] if switches else 0):
                break
            goal_theta = theta.copy()
            goal_theta[model.parameter_layout.goal_slice] = model.goal_from_position(goal)
            controls = solver.solve(
                goal_theta, state, scenario.horizon - k, initial_controls=controls
            ).controls
        state = solver.derivatives.step(state, controls[0], goal_theta)
        controls = controls[1:]
    return schedule


@functools.lru_cache(maxsize=32)
def _switch_interval_schedule(
    base_seed: int, index: int, delta: int, quick: bool
) -> tuple[tuple[int, tuple[float, float, float]], ...]:
    """The goal schedule of a switch-interval case (shared by both methods)."""
    _, guess_seed, rng = case_seeds(base_seed, index)
    # Each Delta draws its own goal directions (the generator is forked by Delta, not by method).
    rng = np.random.default_rng([int(rng.integers(2**32)), delta])
    horizon, first = _switch_interval_size(quick)
    probe = _switching_scenario("probe", horizon, None, [(0, (0.0, 0.0, 1.0))], guess_seed)
    return tuple(relative_goal_schedule(probe, switch_steps(delta, horizon, first), rng))


def _switch_interval_size(quick: bool) -> tuple[int, int]:
    """(horizon, first switch) of the switch-interval study."""
    return (
        (SWITCH_INTERVAL_HORIZON // 5, FIRST_SWITCH // 5)
        if quick
        else (SWITCH_INTERVAL_HORIZON, FIRST_SWITCH)
    )


class SwitchIntervalExperiment(Experiment):
    """The after-switch error against the switch interval Delta: shifting horizon against OCIL."""

    name = "switch-interval"
    description = (
        "switch interval Delta in {10, ..., 60}, T = 80, first switch at k = 20, then every Delta steps "
        "while a whole interval follows, each goal 5 m (horizontal) from the agent in a random direction "
        "at height 1, shifting horizon vs OCIL"
    )
    trajectory_trials = 0

    def _deltas(self, quick: bool) -> tuple[int, ...]:
        return tuple(d // 5 for d in SWITCH_INTERVALS) if quick else SWITCH_INTERVALS

    def settings(self, quick: bool) -> tuple[str, ...]:
        return tuple(f"delta-{d}-{method}" for d in self._deltas(quick) for method in ("shifting", "ocil"))

    @staticmethod
    def _parse(setting: str) -> tuple[int, str]:
        _, delta, method = setting.split("-")
        return int(delta), method

    def scenario(self, spec: TrialSpec) -> Scenario:
        delta, method = self._parse(spec.setting)
        _, guess_seed, _ = case_seeds(spec.base_seed, spec.index)
        horizon, _ = _switch_interval_size(spec.quick)
        schedule = _switch_interval_schedule(spec.base_seed, spec.index, delta, spec.quick)
        return _switching_scenario(
            f"switch-interval-{delta}-{method}", horizon, _method_memory(method), schedule, guess_seed
        )

    def summarize(self, records: dict[str, list[dict]], out_dir: Path, quick: bool) -> Summary:
        from oip_drake import plotting

        summary = Summary()
        deltas = self._deltas(quick)
        horizon, first = _switch_interval_size(quick)
        means: dict[str, list[float]] = {"shifting": [], "ocil": []}
        rows, panels = [], []
        for delta in deltas:
            per_method = {}
            for method in ("shifting", "ocil"):
                trials = records[f"delta-{delta}-{method}"]
                errors = _series(trials)
                per_method[method] = _segment_means(errors, switch_steps(delta, horizon, first), delta)
                means[method].append(float(np.nanmean(per_method[method])))
            wins = float(np.mean(per_method["shifting"] < per_method["ocil"]))
            skipped = {m: _skipped(records[f"delta-{delta}-{m}"]) for m in ("shifting", "ocil")}
            rows.append([
                delta, len(switch_steps(delta, horizon, first)), len(per_method["shifting"]),
                _fmt(np.nanmean(per_method["shifting"])), _fmt(np.nanmean(per_method["ocil"])),
                _fmt(np.nanmedian(per_method["shifting"])), _fmt(np.nanmedian(per_method["ocil"])),
                f"{100 * wins:.0f} %",
                " / ".join(f"{100 * s / max(a, 1):.1f} %" for s, a in skipped.values()),
            ])  # fmt: skip
            summary.numbers[str(delta)] = {
                "shifting": means["shifting"][-1],
                "ocil": means["ocil"][-1],
                "shifting_better_fraction": wins,
            }
        summary.tables.append((
            "After-switch error: per trial, the mean of err13 over the Delta steps k = s .. s + Delta - 1 "
            "after each switch s (all switches pooled), then mean / median over trials",
            ["Delta", "switches", "trials", "shifting mean", "OCIL mean", "shifting median",
             "OCIL median", "shifting better", "skipped updates (shifting / OCIL)"],
            rows,
        ))  # fmt: skip
        summary.figures.append(
            plotting.plot_xy_lines(
                list(deltas), {_label(m): v for m, v in means.items()}, out_dir / "switch_interval_error.png",
                xlabel="switch interval Delta (steps)",
                ylabel=f"mean after-switch err13 ({plotting.GOAL_ERROR_UNITS})",
                title="Mean err13 over the Delta steps after each switch",
            )
        )  # fmt: skip
        shown = [d for d in deltas if d in ((4, 6) if quick else (20, 30))]
        for delta in shown:
            series = []
            for method in ("shifting", "ocil"):
                center, low, high = _band(_series(records[f"delta-{delta}-{method}"]))
                series.append({"label": _label(method), "steps": np.arange(horizon), "center": center,
                               "low": low, "high": high})  # fmt: skip
            panels.append({"title": f"Delta = {delta}: err13 (median, 10-90 %)", "series": series,
                           "vlines": switch_steps(delta, horizon, first)})  # fmt: skip
        if panels:
            summary.figures.append(
                plotting.plot_band_panels(
                    panels,
                    out_dir / "switch_interval_err13.png",
                    f"err13 ({plotting.GOAL_ERROR_UNITS})",
                    ncols=1,
                    dt=SAMPLE_PERIOD,
                )
            )
        counts = ", ".join(f"{d}: {len(switch_steps(d, horizon, first))}" for d in deltas)
        summary.notes.append(
            f"T = {horizon}; switches at k = {first}, {first} + Delta, ... as long as Delta steps follow "
            f"the switch (switches per case, by Delta: {counts}). Goals: horizontal distance 5 from the "
            "agent's position at the switch (and at k = 0), direction uniform, height 1; noise 0, "
            "+-25 % non-goal guesses, the switching-run filter (P0 1e-7, goal position 1e-4, R 1e-7)."
        )
        return summary


MEMORY_VALUES = (5, 10, 20)
DRIFT_PER_STEP = 0.1
#: The drifting target's horizon: the agent re-plans (cold) every step, so this bounds the cost.
DRIFT_HORIZON = 60


class MemoryExperiment(Experiment):
    """The goal error against the memory T_m, on R2 and on a drifting target."""

    name = "memory"
    description = "T_m in {5, 10, 20} on R2 and on a target drifting 0.1 m per step, +-25 % guesses"

    def settings(self, quick: bool) -> tuple[str, ...]:
        return tuple(f"{case}-tm{m}" for case in ("r2", "drift") for m in MEMORY_VALUES)

    def scenario(self, spec: TrialSpec) -> Scenario:
        case, memory = spec.setting.split("-tm")
        _, guess_seed, rng = case_seeds(spec.base_seed, spec.index)
        if case == "r2":
            horizon = 25 if spec.quick else 100
            schedule = [(0, (2.0, 10.0, 1.0)), (_scaled(20, spec.quick), (10.0, 5.0, 1.0)),
                        (_scaled(60, spec.quick), (10.0, 10.0, 1.0))]  # fmt: skip
        else:
            horizon = 15 if spec.quick else DRIFT_HORIZON
            angle = rng.uniform(-math.pi, math.pi)
            step = DRIFT_PER_STEP * np.array([math.cos(angle), math.sin(angle)])
            schedule = [(k, (2.0 + k * step[0], 10.0 + k * step[1], 1.0)) for k in range(horizon)]
        return _switching_scenario(f"memory-{spec.setting}", horizon, int(memory), schedule, guess_seed)

    def summarize(self, records: dict[str, list[dict]], out_dir: Path, quick: bool) -> Summary:
        from oip_drake import plotting

        summary = Summary()
        rows, panels = [], []
        for case, title in (("r2", "R2 (switches at 20, 60)"), ("drift", "target drifting 0.1 m/step")):
            series = []
            for memory in MEMORY_VALUES:
                trials = records[f"{case}-tm{memory}"]
                errors = _series(trials)
                T = errors.shape[1]
                tail = np.nanmean(errors[:, T // 2 :], axis=1)
                skipped, attempted = _skipped(trials)
                rows.append([
                    title, memory, len(trials), _fmt(np.nanmean(errors[:, -1])),
                    _fmt(np.nanmedian(errors[:, -1])), _fmt(np.nanmean(tail)),
                    _fmt(np.nanmean(_series(trials, "goal_position_error")[:, -1])),
                    f"{100 * skipped / max(attempted, 1):.1f} %",
                ])  # fmt: skip
                center, low, high = _band(errors)
                series.append({"label": f"T_m = {memory}", "steps": np.arange(T), "center": center,
                               "low": low, "high": high})  # fmt: skip
                summary.numbers[f"{case}-tm{memory}"] = float(np.nanmean(errors[:, -1]))
            vlines = [
                s
                for s, _ in self.scenario(TrialSpec(self.name, f"{case}-tm5", 0, 0, quick)).goal_schedule[1:]
            ]
            panels.append({
                "title": f"{title}: median, 10-90 % band", "series": series,
                "vlines": vlines if case == "r2" else [],
            })  # fmt: skip
        summary.tables.append((
            "err13 after the last update (mean, median over trials), mean err13 over the second half "
            "(k >= T/2), err3 at the end",
            ["case", "T_m", "trials", "final err13 mean", "final err13 median", "2nd-half err13 mean",
             "final err3 mean", "skipped updates"],
            rows,
        ))  # fmt: skip
        summary.figures.append(
            plotting.plot_band_panels(
                panels,
                out_dir / "memory_err13.png",
                f"err13, median ({plotting.GOAL_ERROR_UNITS})",
                ncols=2,
                dt=SAMPLE_PERIOD,
            )
        )
        summary.notes.append(
            f"Drift: T = {15 if quick else DRIFT_HORIZON}, the goal moves 0.1 m per step in a random "
            "horizontal direction from (2, 10, 1) (a goal schedule with an entry every step; the agent "
            "re-plans each step). R2: T = 100, switches at 20 and 60. Noise 0, +-25 % non-goal guesses, "
            "the switching-run filter."
        )
        return summary


class TimingExperiment(SwitchingExperiment):
    """Per-update wall time of both methods on the R2 schedule."""

    name = "timing"
    description = (
        "per-update time on the R2 schedule (T = 100, switches at 20 and 60), +-25 % guesses, shifting "
        "horizon vs OCIL, with the OCP / PDP / filter split"
    )
    schedule = ((0, (2.0, 10.0, 1.0)), (20, (10.0, 5.0, 1.0)), (60, (10.0, 10.0, 1.0)))
    horizon = 100
    trajectory_trials = 0

    def summarize(self, records: dict[str, list[dict]], out_dir: Path, quick: bool) -> Summary:
        from oip_drake import plotting

        summary = Summary()
        rows, samples, per_step, split = [], {}, {}, {}
        for method, trials in records.items():
            timing = {
                key: np.array([[np.nan if v is None else v for v in r["timing"][key][1:]] for r in trials])
                for key in ("update_seconds", "ocp_seconds", "pdp_seconds", "filter_seconds")
            }
            updates = timing["update_seconds"]
            flat = updates[np.isfinite(updates)]
            samples[_label(method)] = flat
            per_step[_label(method)] = (np.arange(1, updates.shape[1] + 1), np.nanmedian(updates, axis=0))
            parts = [1e3 * np.nanmean(timing[k]) for k in ("ocp_seconds", "pdp_seconds", "filter_seconds")]
            split[_label(method)] = dict(zip(("OCP", "PDP", "filter"), parts, strict=True))
            rows.append([
                _label(method), flat.size, f"{1e3 * np.median(flat):.1f}", f"{1e3 * np.mean(flat):.1f}",
                f"{1e3 * np.percentile(flat, 95):.1f}", f"{1e3 * np.max(flat):.0f}",
                f"{100 * np.mean(flat > SAMPLE_PERIOD):.2f} %",
                f"{parts[0]:.1f} / {parts[1]:.1f} / {parts[2]:.2f}",
            ])  # fmt: skip
            summary.numbers[method] = {
                "median_ms": float(1e3 * np.median(flat)), "p95_ms": float(1e3 * np.percentile(flat, 95)),
                "over_period_fraction": float(np.mean(flat > SAMPLE_PERIOD)),
            }  # fmt: skip
        if not quick:
            rows.append(["reference code, this machine, R2 / R3", "", "105-108 / 180", "", "", "", "", ""])
            rows.append(["paper (desktop i9)", "", "", "60 +- 4", "", "", "", ""])
        summary.tables.append((
            "Per-update wall time (ms) of the estimator, all updates k >= 1 of all trials",
            ["method", "updates", "median", "mean", "p95", "max", "> 150 ms", "mean OCP / PDP / filter"],
            rows,
        ))  # fmt: skip
        summary.figures.append(
            plotting.plot_timing(samples, per_step, SAMPLE_PERIOD, out_dir / "timing.png", split)
        )
        summary.notes.append(
            "Measured inside the worker processes while the study ran with --workers 2 on a 2-vCPU "
            "machine shared with other jobs (one BLAS thread per worker)."
        )
        return summary


_EXPERIMENTS: dict[str, Callable[[], Experiment]] = {
    "noise": NoiseExperiment,
    "two-switches": TwoSwitchesExperiment,
    "three-switches": ThreeSwitchesExperiment,
    "switch-interval": SwitchIntervalExperiment,
    "memory": MemoryExperiment,
    "timing": TimingExperiment,
}


def get_experiment(name: str) -> Experiment:
    """The experiment called ``name`` (one of :data:`EXPERIMENT_NAMES`)."""
    if name not in _EXPERIMENTS:
        raise ValueError(f"experiment: unknown experiment {name!r} (known: {', '.join(EXPERIMENT_NAMES)})")
    return _EXPERIMENTS[name]()


# --- the runner -----------------------------------------------------------------------------------


class SerialExecutor(cf.Executor):
    """An executor that runs each task in the calling process when it is submitted."""

    def submit(self, fn, /, *args, **kwargs) -> cf.Future:
        future: cf.Future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as error:
            if isinstance(error, (KeyboardInterrupt, SystemExit)):
                raise
            future.set_exception(error)
        return future


def process_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A pool of ``workers`` spawned processes, each with one BLAS / OpenMP thread."""
    for variable in _THREAD_VARIABLES:
        os.environ[variable] = "1"
    os.environ.setdefault("MPLBACKEND", "Agg")
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def write_json_atomic(path: Path, data: Any) -> Path:
    """Writes ``data`` as JSON to ``path`` via a temporary file and ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            json.dump(data, stream, allow_nan=False)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def _load_trial(path: Path, spec: TrialSpec) -> dict | None:
    """The stored record of ``spec`` if ``path`` holds a readable one, else None."""
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict):
        return None
    keys = ("experiment", "setting", "index", "base_seed", "quick")
    if any(record.get(key) != getattr(spec, key) for key in keys):
        return None
    return record


class _Progress:
    """A progress line on stderr: count, rate, ETA (rewritten in place on a terminal)."""

    def __init__(self, name: str, total: int, resumed: int, stream=None, every: float = 10.0):
        self.name, self.total, self.resumed = name, total, resumed
        self.stream = sys.stderr if stream is None else stream
        self.every = every
        self.start = time.monotonic()
        self.done = 0
        self.last = -math.inf
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def line(self) -> str:
        elapsed = time.monotonic() - self.start
        rate = self.done / elapsed if elapsed > 0 else 0.0
        remaining = self.total - self.done
        eta = remaining / rate if rate > 0 else math.inf
        text = f"{self.name}: {self.done}/{self.total} trials"
        if self.resumed:
            text += f" (+{self.resumed} resumed)"
        return text + f", {rate:.2f} trials/s, elapsed {_duration(elapsed)}, ETA {_duration(eta)}"

    def update(self) -> None:
        """One more trial finished."""
        self.done += 1
        now = time.monotonic()
        if self.tty:
            print("\r" + self.line(), end="", file=self.stream, flush=True)
        elif now - self.last >= self.every or self.done == self.total:
            print(self.line(), file=self.stream, flush=True)
            self.last = now

    def finish(self) -> None:
        """Ends the line (on a terminal), or reports a study with nothing left to compute."""
        if self.tty and self.done:
            print(file=self.stream, flush=True)
        elif not self.done:
            print(self.line(), file=self.stream, flush=True)


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = round(seconds)
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m{secs:02d}s" if hours else f"{minutes}m{secs:02d}s"


@dataclass
class StudyResult:
    """What :func:`run_study` produced.

    Args:
        out_dir: the study's folder.
        records: setting -> the trial records.
        computed: trials computed by this run.
        resumed: trials kept from an earlier run.
        wall_seconds: wall time of this run (s).
        summary: the tables, notes and figures written.
    """

    out_dir: Path
    records: dict[str, list[dict]]
    computed: int
    resumed: int
    wall_seconds: float
    summary: Summary


def _positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
    return int(value)


def run_study(
    name: str,
    trials: int,
    out_dir: str | os.PathLike,
    *,
    workers: int | None = None,
    executor: cf.Executor | None = None,
    resume: bool = False,
    base_seed: int = 0,
    quick: bool = False,
    progress: bool = True,
    max_in_flight: int | None = None,
) -> StudyResult:
    """Runs ``trials`` cases of every setting of experiment ``name`` and writes its outputs.

    ``executor`` (any :class:`concurrent.futures.Executor`, e.g. ``dask.distributed.Client(...)
    .get_executor()``) runs the tasks; by default a process pool of ``workers`` (default
    ``os.cpu_count()``) spawned processes, or this process when ``workers == 1``. Each finished
    trial is written to ``out_dir/trials/`` as it completes. ``resume`` keeps the trial files of
    a previous run of the same study (same experiment, base seed and size) and computes only the
    missing ones; without it an ``out_dir`` that already holds trial files is an error.

    ``base_seed`` seeds every trial's random case (trial i uses (base_seed, i)); ``quick`` runs a
    scaled-down study (for tests); ``progress`` prints a progress line to stderr; at most
    ``max_in_flight`` tasks are submitted at a time (default: two per worker of the own pool, all
    at once on a given executor).
    """
    experiment = get_experiment(name)
    trials = _positive_int(trials, "trials")
    if workers is not None:
        workers = _positive_int(workers, "workers")
    if isinstance(base_seed, bool) or not isinstance(base_seed, (int, np.integer)) or base_seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {base_seed!r}")
    out = Path(out_dir)
    study_path = out / "study.json"
    meta = {"experiment": name, "base_seed": int(base_seed), "quick": bool(quick)}
    previous_seconds = 0.0
    if study_path.exists() or (out / "trials").exists():
        if not resume:
            raise ValueError(
                f"--out: {out} already holds a study; pass --resume to continue it or choose another folder"
            )
        try:
            stored = json.loads(study_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            stored = dict(meta)
        if any(stored.get(key) != value for key, value in meta.items()):
            raise ValueError(
                f"--resume: {out} holds a different study ({stored.get('experiment')!r}, seed "
                f"{stored.get('base_seed')}, quick {stored.get('quick')}); cannot resume it as {meta}"
            )
        previous_seconds = float(stored.get("wall_seconds", 0.0))
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(study_path, {**meta, "trials": trials, "wall_seconds": previous_seconds})

    start = time.monotonic()
    specs = [
        TrialSpec(name, setting, index, int(base_seed), bool(quick))
        for index in range(trials)
        for setting in experiment.settings(quick)
    ]
    records: dict[tuple[str, int], dict] = {}
    pending = []
    for spec in specs:
        path = out / spec.relative_path
        record = None
        if resume and path.exists():
            record = _load_trial(path, spec)
        if record is None:
            pending.append(spec)
        else:
            records[(spec.setting, spec.index)] = record
    resumed = len(records)

    own_executor = executor is None
    if own_executor:
        count = workers or os.cpu_count() or 1
        executor = SerialExecutor() if count == 1 else process_pool(count)
        if max_in_flight is None and count > 1:
            max_in_flight = 2 * count
    if isinstance(executor, SerialExecutor):
        max_in_flight = 1
    meter = _Progress(name, len(pending), resumed) if progress else None
    try:
        _run_pending(executor, pending, out, records, meter, max_in_flight or len(pending) or 1)
    finally:
        if own_executor:
            executor.shutdown(wait=True, cancel_futures=True)
        write_json_atomic(
            study_path,
            {**meta, "trials": trials, "wall_seconds": previous_seconds + time.monotonic() - start},
        )
    by_setting = {
        setting: [records[(setting, index)] for index in range(trials)]
        for setting in experiment.settings(quick)
    }
    summary = experiment.summarize(by_setting, out, quick)
    wall = previous_seconds + time.monotonic() - start
    write_summary(experiment, summary, out, trials=trials, base_seed=base_seed, quick=quick, wall=wall)
    write_json_atomic(study_path, {**meta, "trials": trials, "wall_seconds": wall})
    return StudyResult(out, by_setting, len(pending), resumed, wall, summary)


def _run_pending(executor, pending, out, records, meter, window: int) -> None:
    queue = list(reversed(pending))
    running: dict[cf.Future, TrialSpec] = {}
    while queue or running:
        while queue and len(running) < window:
            spec = queue.pop()
            running[executor.submit(run_trial, spec)] = spec
        done, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
        for future in done:
            spec = running.pop(future)
            record = future.result()
            write_json_atomic(out / spec.relative_path, record)
            records[(spec.setting, spec.index)] = record
            if meter is not None:
                meter.update()
    if meter is not None:
        meter.finish()


def write_summary(
    experiment: Experiment,
    summary: Summary,
    out: Path,
    *,
    trials: int,
    base_seed: int,
    quick: bool,
    wall: float,
) -> tuple[Path, Path]:
    """Writes ``summary.json`` and ``summary.md`` of a study into ``out``.

    The ``experiment``, its ``summary``, the number of ``trials`` per setting, the ``base_seed``,
    ``quick`` and the ``wall`` time (s) go into both files; returns their paths.
    """
    data = {
        "experiment": experiment.name,
        "description": experiment.description,
        "trials_per_setting": trials,
        "base_seed": base_seed,
        "quick": quick,
        "wall_seconds": wall,
        "tables": [{"title": t, "headers": h, "rows": r} for t, h, r in summary.tables],
        "numbers": summary.numbers,
        "notes": summary.notes,
        "figures": [path.name for path in summary.figures],
    }
    json_path = write_json_atomic(out / "summary.json", _jsonable(data))
    lines = [
        f"## {experiment.name}",
        "",
        f"{experiment.description}. {trials} trials per setting, base seed {base_seed}"
        + (", quick (CI) size" if quick else "")
        + f", wall time {_duration(wall)}.",
        "",
    ]
    for title, headers, rows in summary.tables:
        lines += [f"{title}:", "", markdown_table(headers, rows)]
    lines += [note + "\n" for note in summary.notes]
    lines += [f"![{path.stem}]({path.name})" for path in summary.figures]
    md_path = out / "summary.md"
    md_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return json_path, md_path


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


__all__ = [
    "EXPERIMENT_NAMES",
    "Experiment",
    "SerialExecutor",
    "StudyResult",
    "TrialSpec",
    "built_diagrams",
    "case_seeds",
    "deterministic_part",
    "get_experiment",
    "markdown_table",
    "process_pool",
    "relative_goal_schedule",
    "run_study",
    "run_trial",
    "switch_steps",
    "trial_diagram",
    "write_json_atomic",
]
