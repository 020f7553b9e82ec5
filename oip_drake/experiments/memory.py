"""The study ``memory``: the goal error against the memory T_m, on R2 and on a drifting target."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from oip_drake.experiments.base import (
    SAMPLE_PERIOD,
    Experiment,
    TrialSpec,
    case_seeds,
    scaled,
    switching_scenario,
)
from oip_drake.experiments.summaries import Summary, band, fmt, skipped_updates, trial_series
from oip_drake.scenarios import Scenario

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
            schedule = [(0, (2.0, 10.0, 1.0)), (scaled(20, spec.quick), (10.0, 5.0, 1.0)),
                        (scaled(60, spec.quick), (10.0, 10.0, 1.0))]  # fmt: skip
        else:
            horizon = 15 if spec.quick else DRIFT_HORIZON
            angle = rng.uniform(-math.pi, math.pi)
            step = DRIFT_PER_STEP * np.array([math.cos(angle), math.sin(angle)])
            schedule = [(k, (2.0 + k * step[0], 10.0 + k * step[1], 1.0)) for k in range(horizon)]
        return switching_scenario(f"memory-{spec.setting}", horizon, int(memory), schedule, guess_seed)

    def summarize(self, records: dict[str, list[dict]], out_dir: Path, quick: bool) -> Summary:
        from oip_drake import plotting

        summary = Summary()
        rows, panels = [], []
        for case, title in (("r2", "R2 (switches at 20, 60)"), ("drift", "target drifting 0.1 m/step")):
            series = []
            for memory in MEMORY_VALUES:
                trials = records[f"{case}-tm{memory}"]
                errors = trial_series(trials)
                T = errors.shape[1]
                tail = np.nanmean(errors[:, T // 2 :], axis=1)
                skipped, attempted = skipped_updates(trials)
                rows.append([
                    title, memory, len(trials), fmt(np.nanmean(errors[:, -1])),
                    fmt(np.nanmedian(errors[:, -1])), fmt(np.nanmean(tail)),
                    fmt(np.nanmean(trial_series(trials, "goal_position_error")[:, -1])),
                    f"{100 * skipped / max(attempted, 1):.1f} %",
                ])  # fmt: skip
                center, low, high = band(errors)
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
