"""The switching studies ``two-switches`` and ``three-switches``: a fixed goal schedule, the
shifting horizon against OCIL on identical cases (:class:`SwitchingExperiment`, also the base of
the ``timing`` study)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np

from oip_drake.experiments.base import (
    SAMPLE_PERIOD,
    Experiment,
    TrialSpec,
    case_seeds,
    method_memory,
    scaled,
    switching_scenario,
)
from oip_drake.experiments.summaries import (
    Summary,
    band,
    fmt,
    method_label,
    non_finite_trials,
    segment_means,
    skipped_updates,
    top_view_panel,
    trial_series,
)
from oip_drake.scenarios import Scenario


class SwitchingExperiment(Experiment):
    """A fixed goal schedule, shifting horizon (T_m = 10) against OCIL on identical cases."""

    schedule: tuple[tuple[int, tuple[float, float, float]], ...] = ()
    horizon = 120
    reference: ClassVar[dict[str, dict[int, float]]] = {}
    table_steps: tuple[int, ...] = ()

    def _schedule(self, quick: bool) -> list[tuple[int, tuple[float, ...]]]:
        return [(scaled(step, quick) if step else 0, goal) for step, goal in self.schedule]

    def _horizon(self, quick: bool) -> int:
        return scaled(self.horizon, quick)

    def settings(self, quick: bool) -> tuple[str, ...]:
        return ("shifting", "ocil")

    def scenario(self, spec: TrialSpec) -> Scenario:
        _, guess_seed, _ = case_seeds(spec.base_seed, spec.index)
        return switching_scenario(
            f"{self.name}-{spec.setting}", self._horizon(spec.quick), method_memory(spec.setting),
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
        table_steps = [scaled(k, quick) if k != self.horizon - 1 else T - 1 for k in self.table_steps]
        rows, series = [], []
        after = {}
        for method, trials in records.items():
            errors = trial_series(trials)
            after[method] = segment_means(errors, [switches[0]], T - switches[0])
            skipped, attempted = skipped_updates(trials)
            rows.append(
                [f"ours, {method_label(method)} (mean of {len(trials)})"]
                + [fmt(np.nanmean(errors[:, k])) for k in table_steps]
                + [fmt(np.nanmean(after[method])), fmt(np.nanmedian(after[method])),
                   f"{100 * skipped / max(attempted, 1):.1f} %", non_finite_trials(trials)]
            )  # fmt: skip
            center, low, high = band(errors)
            series.append({"label": method_label(method), "steps": np.arange(T), "center": center,
                           "low": low, "high": high})  # fmt: skip
        if not quick:
            for method, values in self.reference.items():
                rows.append(
                    [f"reference code, {method_label(method)} (1 run, exact guess)"]
                    + [fmt(values.get(k, np.nan)) for k in table_steps] + ["", "", "", ""]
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
            panels = [top_view_panel(f"k = {k}", with_trajectory, k) for k in steps]
            summary.figures.append(
                plotting.plot_top_view_panels(panels, out_dir / f"{figure_name}_top_views.png")
            )
        return summary

    @staticmethod
    def _segment_table(records: dict[str, list[dict]], switches: list[int], T: int, numbers: dict) -> tuple:
        """Per goal segment after a switch: the per-trial mean err13 over the segment, both methods."""
        rows = []
        ends = [*switches[1:], T]
        errors = {method: trial_series(trials) for method, trials in records.items()}
        for start, end in zip(switches, ends, strict=True):
            means = {m: segment_means(e, [start], end - start) for m, e in errors.items()}
            wins = float(np.mean(means["shifting"] < means["ocil"]))
            rows.append([
                f"switch at {start} (k = {start} .. {end - 1})",
                fmt(np.nanmean(means["shifting"])), fmt(np.nanmean(means["ocil"])),
                fmt(np.nanmedian(means["shifting"])), fmt(np.nanmedian(means["ocil"])),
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
