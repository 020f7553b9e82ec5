"""The ``switch-tracking`` study: does estimating the start state cost switch tracking?

The estimated start state (the default) against the observed one, on the two-switches schedule and
on switch-interval cases with Delta = 20 and 30, at noise 0 and with normal noise 0.05 on every
observed entry; the shifting horizon (T_m = 10) throughout. Variants of the estimated start
state run beside them: at both levels ``estimated-no-walk`` (without the goal's random walk, the
default before it), ``estimated-boost`` (the start-state drift boost at its defaults: Q_xi raised
after a change of course, lowered while the innovations are smooth), and at noise 0
``estimated-tight`` (R_start = R / 1000). The runs of a trial
index share their case: goals, initial guess and noise. The figure of merit is the mean err13
over the 10 steps after each switch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from oip_drake.experiments.base import SAMPLE_PERIOD, Experiment, TrialSpec, case_seeds
from oip_drake.experiments.noise import noise_filter
from oip_drake.experiments.summaries import Summary, band, fmt, skipped_updates, trial_series
from oip_drake.experiments.switch_interval import SwitchIntervalExperiment
from oip_drake.experiments.switching import TwoSwitchesExperiment
from oip_drake.scenarios import Scenario

#: The cases: the two-switches schedule and switch-interval cases with these intervals (steps).
TRACKING_CASES = ("two-switches", "delta-20", "delta-30")
#: Normal noise (standard deviation) on every observed entry.
TRACKING_NOISE = {"normal-0": 0.0, "normal-0.05": 0.05}
START_METHODS = ("estimated", "observed")
#: At noise 0 also the estimated start state whose noise covariance (R_start) is R / 1000: the
#: observation is nearly trusted as the state, as it is exact there.
TIGHT_START = "estimated-tight"
TIGHT_START_FACTOR = 1e-3
#: At every noise level also the estimated start state with the drift boost at its defaults
#: (``filter.start_process_boost``: Q_xi = 10 R for 20 steps after a change of course, R / 50
#: while the innovations are smooth).
BOOSTED_START = "estimated-boost"
#: At every noise level also the estimated start state without the goal's random walk
#: (``filter.Q_goal_position`` 0: a constant goal, the default before the walk).
NO_WALK_START = "estimated-no-walk"
#: The variants of the estimated start state, in the summary's order.
VARIANTS = (NO_WALK_START, TIGHT_START, BOOSTED_START)
#: The filter entries that the variants other than ``estimated-tight`` change.
VARIANT_FILTERS = {NO_WALK_START: {"Q_goal_position": 0.0}, BOOSTED_START: {"start_process_boost": True}}


def _start_methods(noise: str) -> tuple[str, ...]:
    tight = (TIGHT_START,) if noise == "normal-0" else ()
    return (*START_METHODS, NO_WALK_START, *tight, BOOSTED_START)


#: Steps after each switch over which err13 is averaged.
AFTER_SWITCH_STEPS = 10


class SwitchTrackingExperiment(Experiment):
    """Estimated against observed start state after goal switches, at noise 0 and 0.05."""

    name = "switch-tracking"
    description = (
        "estimated vs observed start state after goal switches: two-switches and switch-interval "
        "(Delta = 20, 30), shifting horizon T_m = 10, noise 0 and normal 0.05 on all entries; at both "
        "also the estimated start state without the goal's random walk and with the drift boost; at noise 0 "
        "with R_start = R / 1000"
    )
    trajectory_trials = 0

    def settings(self, quick: bool) -> tuple[str, ...]:
        return tuple(
            f"{case}/{noise}/{start}"
            for case in TRACKING_CASES
            for noise in TRACKING_NOISE
            for start in _start_methods(noise)
        )

    def scenario(self, spec: TrialSpec) -> Scenario:
        case, noise, start = spec.setting.split("/")
        if case == "two-switches":
            base = TwoSwitchesExperiment().scenario(TrialSpec("two-switches", "shifting", spec.index,
                                                              spec.base_seed, spec.quick))  # fmt: skip
        else:
            delta = int(case.split("-")[1])
            delta = delta // 5 if spec.quick else delta
            base = SwitchIntervalExperiment().scenario(
                TrialSpec(
                    "switch-interval", f"delta-{delta}-shifting", spec.index, spec.base_seed, spec.quick
                )
            )
        sigma = TRACKING_NOISE[noise]
        overrides: dict = {
            "name": f"switch-tracking-{case}-{noise}-{start}",
            "start_state": "observed" if start == "observed" else "estimated",
        }
        if sigma > 0:
            noise_seed, _, _ = case_seeds(spec.base_seed, spec.index)
            overrides["noise"] = {"kind": "normal", "sigma": sigma, "seed": noise_seed}
            overrides["filter"] = noise_filter("normal", sigma)
        if start == TIGHT_START:
            overrides["filter"] = {**base.filter.to_dict(), "R_start": TIGHT_START_FACTOR * base.filter.R}
        if start in VARIANT_FILTERS:
            overrides["filter"] = {**overrides.get("filter", base.filter.to_dict()), **VARIANT_FILTERS[start]}
        return base.with_overrides(**overrides)

    def summarize(self, records: dict[str, list[dict]], out_dir: Path, quick: bool) -> Summary:
        from oip_drake import plotting

        summary = Summary()
        rows, panels = [], []
        length = max(1, AFTER_SWITCH_STEPS // 5) if quick else AFTER_SWITCH_STEPS
        for case in TRACKING_CASES:
            for noise in TRACKING_NOISE:
                after, series, entry, trial_means = {}, [], {}, {}
                methods = [m for m in _start_methods(noise) if f"{case}/{noise}/{m}" in records]
                for start in methods:
                    trials = records[f"{case}/{noise}/{start}"]
                    errors = trial_series(trials)
                    switches = trials[0]["switch_steps"]
                    per_trial = np.stack(
                        [np.nanmean(errors[:, s : s + length], axis=1) for s in switches], axis=1
                    )
                    trial_means[start] = per_trial
                    after[start] = [float(v) for v in np.nanmean(per_trial, axis=0)]
                    skipped, attempted = skipped_updates(trials)
                    entry[start] = {
                        "after_switch_mean": after[start],
                        "after_switch_median": [float(v) for v in np.nanmedian(per_trial, axis=0)],
                        "before_first_switch_mean": float(np.nanmean(errors[:, switches[0] - 1])),
                        "final_mean": float(np.nanmean(errors[:, -1])),
                        "final_median": float(np.nanmedian(errors[:, -1])),
                        "skipped_fraction": skipped / max(attempted, 1),
                    }
                    center, low, high = band(errors)
                    if start != TIGHT_START:  # in the table only: four series keep the figure readable
                        series.append({"label": f"{start} start state", "steps": np.arange(errors.shape[1]),
                                       "center": center, "low": low, "high": high})  # fmt: skip
                ratios = {
                    m: [e / o for e, o in zip(after[m], after["observed"], strict=True)]
                    for m in methods
                    if m != "observed"
                }
                wins = {
                    m: [float(v) for v in np.mean(trial_means[m] < trial_means["observed"], axis=0)]
                    for m in ratios
                }
                entry["ratio"] = ratios["estimated"]
                entry["better_than_observed_fraction"] = wins["estimated"]
                for method in VARIANTS:
                    if method in ratios:
                        entry[f"ratio_{method}"] = ratios[method]
                summary.numbers[f"{case}/{noise}"] = entry
                for start in methods:
                    values = entry[start]
                    rows.append([
                        case, noise, start, len(records[f"{case}/{noise}/{start}"]),
                        " / ".join(fmt(v) for v in values["after_switch_mean"]),
                        " / ".join(fmt(v) for v in values["after_switch_median"]),
                        " / ".join(f"{r:.2f}" for r in ratios[start]) if start in ratios else "",
                        " / ".join(f"{100 * w:.0f} %" for w in wins[start]) if start in wins else "",
                        fmt(values["before_first_switch_mean"]), fmt(values["final_mean"]),
                        f"{100 * values['skipped_fraction']:.1f} %",
                    ])  # fmt: skip
                panels.append(
                    {
                        "title": f"{case}, {noise}: err13 (median, 10-90 %)",
                        "series": series,
                        "vlines": switches,
                    }
                )
        summary.tables.append((
            f"err13 after each switch s: per trial the mean over k = s .. s + {length - 1}, then the mean "
            "and the median over trials (one number per switch); ratio = the mean against the observed start "
            "state's; better = the fraction of trials in which it is below the observed start state's; "
            "before = mean err13 at the step before the first switch; final = mean err13 at the last step",
            ["case", "noise", "start state", "trials", "after each switch, mean", "median", "ratio of means",
             "better than observed", "before first switch", "final", "skipped updates"],
            rows,
        ))  # fmt: skip
        summary.notes.append(
            "Shifting horizon T_m = 10; the cases of two-switches and switch-interval (+-25 % non-goal "
            "guesses). Noise 0: the switching-run filter (R 1e-7); noise 0.05: R = 0.0025 (the true "
            "variance), P0 1e-4 and 10 on the goal position. Every start state sees the same noise. "
            "The estimated start state has the goal's random walk (Q 1e-4 per step on the goal's position "
            f"entries, the default); {NO_WALK_START}: without it (filter.Q_goal_position 0). "
            f"{TIGHT_START} (noise 0 only): the estimated start state with R_start = R / 1000. "
            f"{BOOSTED_START}: the estimated start state with the start-state drift boost "
            "(filter.start_process_boost at its defaults: Q_xi = 10 R_start for 20 steps after the "
            "innovation's step-to-step change jumps above 5x its median over the last 10 updates, and "
            "Q_xi / 50 while the median change is at most half the median innovation, i.e. smooth "
            "innovations of a model error rather than noise's white ones)."
        )
        summary.figures.append(
            plotting.plot_band_panels(
                panels,
                out_dir / "switch_tracking_err13.png",
                f"err13 ({plotting.GOAL_ERROR_UNITS})",
                ncols=2,
                dt=SAMPLE_PERIOD,
            )
        )
        return summary
