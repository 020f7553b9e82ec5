"""The fixed-goal study ``noise``: the final goal error against the observation noise level."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from oip_drake.experiments.base import (
    RELATIVE_SPREAD,
    SAMPLE_PERIOD,
    Experiment,
    TrialSpec,
    case_seeds,
    filter_values,
    method_memory,
)
from oip_drake.experiments.summaries import (
    Summary,
    band,
    fmt,
    method_label,
    non_finite_trials,
    skipped_updates,
    top_view_panel,
    trial_series,
)
from oip_drake.scenarios import Scenario


def _add_series(panels: dict[str, dict], level: str, series: dict) -> None:
    """Appends ``series`` to the figure panel of noise ``level`` in ``panels`` (made at first use)."""
    panels.setdefault(level, {"title": level.replace("-", " "), "series": []})["series"].append(series)


def hover_with_velocity(velocity: Sequence[float]) -> list[float]:
    """The quadrotor's hover state at the origin with linear ``velocity`` (3 numbers)."""
    state = [0.0] * 13
    state[3:6] = [float(v) for v in velocity]
    state[6] = 1.0
    return state


#: The reference code's filter settings per noise level of its fixed-goal study (kept for
#: reproductions; the study itself uses :func:`noise_filter`).
REFERENCE_NOISE_FILTERS: dict[str, dict] = {
    "normal-0": filter_values(1e-7, 1e3, 1e-9),
    "normal-0.2": filter_values(0.01, 1e3, 0.2),
    "normal-0.5": {"P0": 0.0, "P0_goal_position": 10.0, "R": 0.5, "Q": 0.0, "floor": 1e-8},
    "uniform-0.1": filter_values(1e-8, 1e4, 1e-7),
    "uniform-0.5": filter_values(1e-9, 1e4, 1e-7),
    "uniform-1.0": filter_values(1e-11, 1e5, 1e-7),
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
#: The shifting horizon's start-state drift per window shift in this study, as a fraction of R
#: (filter ``Q_start``; the estimator's default, Q_xi = R, lets the window follow an agent that
#: re-planned, which a fixed goal does not need). Measured on the study's 100 trials at normal
#: 0.5 / uniform 1.0: Q_xi = R left the median err3 at k = 40 above the one at k = 10 (120 / 127
#: against 107 / 111); 0.01 R gave 47 / 60 and a better final median, but 16 / 22 trials swung
#: above 1000 on the way and 14 / 20 ended above 1 (7 / 14 with R); 0.1 R gave 80 / 85, the same
#: final median as 0.01 R, and 6 / 12 trials ending above 1 (R: 7 / 14), 4 / 1 swings.
FIXED_GOAL_START_DRIFT = 0.1
#: The comparison the authors' noise study makes: OCIL handed the true initial state (the first
#: observation exact, the OCP started from it), at these levels.
KNOWN_START_METHOD = "ocil-x0"
KNOWN_START_LEVELS = ("normal-0.2", "normal-0.5")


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


class NoiseExperiment(Experiment):
    """The fixed-goal study: final goal error against the observation noise level."""

    name = "noise"
    description = (
        "fixed goal, T = 80, random goals and start velocities, +-25 % non-goal guesses, OCIL (full "
        "horizon) and the shifting horizon T_m = 10 (start-state drift Q_start = 0.1 R), six noise "
        "levels, R = the true noise variance; at normal 0.2 and 0.5 also OCIL handed the true initial state"
    )

    def settings(self, quick: bool) -> tuple[str, ...]:
        return tuple(f"{level}/{method}" for level in NOISE_LEVELS for method in NOISE_METHODS) + tuple(
            f"{level}/{KNOWN_START_METHOD}" for level in KNOWN_START_LEVELS
        )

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
        known_start = method == KNOWN_START_METHOD
        settings = noise_filter(kind, sigma)
        if method == "shifting":
            settings["Q_start"] = FIXED_GOAL_START_DRIFT * settings["R"]
        return Scenario(
            name=f"noise-{level}-{method}",
            horizon=20 if spec.quick else 80,
            memory=None if known_start else method_memory(method),
            initial_state=hover_with_velocity(velocity),
            goal_schedule=[{"step": 0, "goal": goal}],
            noise={"kind": kind, "sigma": sigma, "seed": noise_seed, "first_step": 1 if known_start else 0},
            initial_guess={"relative_spread": RELATIVE_SPREAD, "seed": guess_seed},
            filter=settings,
            start_state="observed" if known_start else "estimated",
        )

    def snapshot_steps(self, scenario: Scenario) -> tuple[int, ...]:
        T = scenario.horizon
        return (T // 4, T // 2, T - 1)

    def summarize(self, records: dict[str, list[dict]], out_dir: Path, quick: bool) -> Summary:
        from oip_drake import plotting

        summary = Summary()
        rows, panels, median_panels = [], {}, {}
        checkpoints = (5, 10, 19) if quick else (10, 40, 79)
        for setting, trials in records.items():
            level, method = setting.split("/")
            errors = trial_series(trials)
            position = trial_series(trials, "goal_position_error")
            skipped, attempted = skipped_updates(trials)
            medians = [float(np.nanmedian(position[:, k])) for k in checkpoints]
            rows.append([
                level, method, len(trials), fmt(np.nanmedian(errors[:, -1])),
                fmt(np.nanmedian(position[:, -1])), *(fmt(v) for v in medians),
                f"{100 * skipped / max(attempted, 1):.2f} %", non_finite_trials(trials),
            ])  # fmt: skip
            mean, std = np.nanmean(errors, axis=0), np.nanstd(errors, axis=0)
            _add_series(panels, level, {
                "label": f"{method_label(method)}: mean err13, band +-3 std",
                "steps": np.arange(errors.shape[1]), "center": mean, "low": mean - 3 * std,
                "high": mean + 3 * std,
            })  # fmt: skip
            centre, low, high = band(position)
            _add_series(median_panels, level, {
                "label": f"{method_label(method)}: median err3, band 10-90 %",
                "steps": np.arange(position.shape[1]), "center": centre, "low": low, "high": high,
            })  # fmt: skip
            summary.numbers[setting] = {
                "final_err3_median": float(np.nanmedian(position[:, -1])),
                "final_err13_median": float(np.nanmedian(errors[:, -1])),
                "final_err13_mean": float(np.nanmean(errors[:, -1])),
                "err3_median_at": {str(k): v for k, v in zip(checkpoints, medians, strict=True)},
                "skipped_fraction": skipped / max(attempted, 1),
                "nan_trials": non_finite_trials(trials),
                "trials": len(trials),
            }
        summary.tables.append((
            "Goal error after the update at k (err13; err3 = position entries only), medians over trials",
            ["noise", "method", "trials", "final err13", "final err3",
             *(f"err3 at k = {k}" for k in checkpoints), "skipped updates", "trials with NaN"],
            rows,
        ))  # fmt: skip
        for figure_panels, name, ylabel, title in (
            (panels, "noise_err13.png", f"err13, mean ({plotting.GOAL_ERROR_UNITS})",
             "Fixed goal: goal error over time per noise level (mean, +-3 std)"),
            (median_panels, "noise_err3_median.png", f"err3, median ({plotting.POSITION_ERROR_UNITS})",
             "Fixed goal: goal position error per noise level (median, band 10-90 % of trials)"),
        ):  # fmt: skip
            summary.figures.append(
                plotting.plot_band_panels(
                    list(figure_panels.values()),
                    out_dir / name,
                    ylabel=ylabel,
                    ncols=3,
                    dt=SAMPLE_PERIOD,
                    suptitle=title,
                )
            )
        trajectory = next((r for r in records.get("normal-0.5/shifting", []) if "trajectory" in r), None)
        if trajectory is not None:
            summary.figures.append(
                plotting.plot_top_view_panels(
                    [top_view_panel("normal 0.5, shifting horizon, trial 0", {"shifting": trajectory}, None)],
                    out_dir / "noise_trajectory.png",
                )
            )
        summary.notes.append(
            "Uniform noise of level a is uniform on [-a, a]; normal noise of level s has standard "
            "deviation s; noise is added to all 13 observed state entries. The estimator estimates "
            "the window's start state jointly with theta (start_state = estimated); with the shifting "
            f"horizon its drift per window shift is Q_start = {FIXED_GOAL_START_DRIFT} R (a fixed goal; "
            "the estimator's default, R, is for goals that switch). "
            f"{KNOWN_START_METHOD}: the authors' setup on the same trials, OCIL handed the true "
            "initial state (the observation at k = 0 exact, the OCP started from it, start_state = "
            "observed), which a user does not have; our filter settings."
        )
        return summary
