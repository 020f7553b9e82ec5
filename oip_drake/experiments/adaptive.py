"""The study ``adaptive``: adaptive memory against fixed windows and OCIL, with and without noise.

Every case comes from another study's recipe (the same goals, initial guesses and filters): R2
(the memory study's), R4 (R3's goal schedule, T_m in place of the full horizon), three-switches,
switch-interval at Delta = 20 and 30, and the noise study's fixed goal (no switch: every
detection there is a false alarm). Each case runs at noise 0 and with normal noise 0.05 and 0.2
on every observed entry (R the true variance, the noise study's filter), with adaptive memory
(uncapped, and with its window capped at 20 steps), fixed T_m in {5, 10, 20} and OCIL. Within
one trial index every method sees the same case and noise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from oip_drake.experiments.base import (
    SAMPLE_PERIOD,
    Experiment,
    TrialSpec,
    case_seeds,
    switching_scenario,
)
from oip_drake.experiments.memory import MemoryExperiment
from oip_drake.experiments.noise import NoiseExperiment, noise_filter
from oip_drake.experiments.summaries import Summary, band, fmt, skipped_updates, trial_series
from oip_drake.experiments.switch_interval import SwitchIntervalExperiment
from oip_drake.experiments.switching import ThreeSwitchesExperiment
from oip_drake.scenarios import Scenario

#: The cases, by setting name: a title each.
ADAPTIVE_CASES = {
    "r2": "R2 (switches at 20, 60)",
    "r4": "R4 (switches at 50, 80)",
    "three-switches": "three switches (50, 80, 100)",
    "delta-20": "switch interval 20",
    "delta-30": "switch interval 30",
    "fixed": "fixed goal",
}
#: Noise levels (normal sigma on every observed entry), by setting name.
ADAPTIVE_NOISE = {"noise-0": 0.0, "normal-0.05": 0.05, "normal-0.2": 0.2}
#: Methods, by setting name: the scenario's ``memory``. "adaptive-20" is adaptive memory with its
#: window capped at 20 steps (``max_memory``): uncapped, the window grows while the goal holds,
#: which left the final error at noise 0 above the fixed windows'.
ADAPTIVE_METHODS = {
    "adaptive": "adaptive",
    "adaptive-20": {"adaptive": {"max_memory": 20}},
    "tm5": 5,
    "tm10": 10,
    "tm20": 20,
    "ocil": None,
}
#: Updates after each switch (k = s + 1 .. s + 10) over which err13 is averaged; at k = s no
#: observation has seen the switch, so that step's error is the same for every method.
AFTER_SWITCH_STEPS = 10
#: A detection within this many steps after a switch s (k = s + 1 .. s + 15, the first since it)
#: is that switch's detection; any other detection is a false alarm. At k = s no observation has
#: seen the switch, so a detection there is a false alarm.
DETECTION_WINDOW = 15
#: A detection at k = 1 .. START_STEPS before the first switch (any, on the fixed goal) is a start
#: detection, not a false alarm: the goal guess (the origin) is far off at first, and the detector
#: that restarts the window then has seen the first estimate settle, not noise. The false-alarm
#: rate counts the detections and updates after it.
START_STEPS = DETECTION_WINDOW
_R3_SCHEDULE = ((0, (2.0, 10.0, 1.0)), (50, (10.0, 8.0, 1.0)), (80, (0.0, 5.0, 1.0)))


def method_name(method: str) -> str:
    """The label of a method in tables and legends."""
    labels = {"adaptive": "adaptive", "adaptive-20": "adaptive, max_memory 20", "ocil": "OCIL"}
    return labels.get(method, f"T_m = {method[2:]}")


def _is_adaptive(method: str) -> bool:
    return method.startswith("adaptive")


class AdaptiveExperiment(Experiment):
    """Adaptive memory against fixed T_m and OCIL: after-switch error, detections, false alarms."""

    name = "adaptive"
    description = (
        "adaptive memory (uncapped, and with max_memory 20) against T_m in {5, 10, 20} and OCIL on R2, R4, "
        "three-switches, switch interval 20 and 30 and a fixed goal, at noise 0 and normal 0.05 and 0.2 "
        "on all entries"
    )
    trajectory_trials = 0

    def settings(self, quick: bool) -> tuple[str, ...]:
        if quick:
            return tuple(f"{c}/{n}/{m}" for c in ("r2", "fixed") for n in ("noise-0", "normal-0.2")
                         for m in ("adaptive", "adaptive-20", "tm5"))  # fmt: skip
        return tuple(f"{c}/{n}/{m}" for c in ADAPTIVE_CASES for n in ADAPTIVE_NOISE for m in ADAPTIVE_METHODS)

    def scenario(self, spec: TrialSpec) -> Scenario:
        case, noise, method = spec.setting.split("/")
        base = self._case(case, spec)
        memory = ADAPTIVE_METHODS[method]
        if spec.quick and isinstance(memory, dict):
            memory = {"adaptive": _quick_settings(memory["adaptive"])}
        overrides: dict = {"name": f"adaptive-{case}-{noise}-{method}", "memory": memory}
        sigma = ADAPTIVE_NOISE[noise]
        if sigma > 0:
            noise_seed, _, _ = case_seeds(spec.base_seed, spec.index)
            overrides["noise"] = {"kind": "normal", "sigma": sigma, "seed": noise_seed}
            overrides["filter"] = noise_filter("normal", sigma)
        return base.with_overrides(**overrides)

    @staticmethod
    def _case(case: str, spec: TrialSpec) -> Scenario:
        """The case's scenario from its study's recipe (trial ``spec``'s random case)."""
        if case == "r2":
            return MemoryExperiment().scenario(
                TrialSpec("memory", "r2-tm10", spec.index, spec.base_seed, spec.quick)
            )
        if case == "r4":
            _, guess_seed, _ = case_seeds(spec.base_seed, spec.index)
            schedule = [(s // 4 if spec.quick else s, g) for s, g in _R3_SCHEDULE]
            return switching_scenario("adaptive-r4", 30 if spec.quick else 120, 10, schedule, guess_seed)
        if case == "three-switches":
            return ThreeSwitchesExperiment().scenario(
                TrialSpec("three-switches", "shifting", spec.index, spec.base_seed, spec.quick)
            )
        if case.startswith("delta-"):
            delta = int(case.split("-")[1])
            delta = delta // 5 if spec.quick else delta
            return SwitchIntervalExperiment().scenario(
                TrialSpec(
                    "switch-interval", f"delta-{delta}-shifting", spec.index, spec.base_seed, spec.quick
                )
            )
        # The noise study's OCIL trial: its filter is the estimator's default for the start state
        # (that study's shifting horizon lowers the start-state drift for its fixed goal).
        return NoiseExperiment().scenario(
            TrialSpec("noise", "normal-0/ocil", spec.index, spec.base_seed, spec.quick)
        )

    def summarize(self, records: dict[str, list[dict]], out_dir: Path, quick: bool) -> Summary:
        from oip_drake import plotting

        summary = Summary()
        length = max(1, AFTER_SWITCH_STEPS // 5) if quick else AFTER_SWITCH_STEPS
        cases = sorted({key.split("/")[0] for key in records}, key=list(ADAPTIVE_CASES).index)
        noises = sorted({key.split("/")[1] for key in records}, key=list(ADAPTIVE_NOISE).index)
        panels, comparison = [], []
        for noise in noises:
            rows = []
            for case in cases:
                statistics = {}
                for method in ADAPTIVE_METHODS:
                    trials = records.get(f"{case}/{noise}/{method}")
                    if not trials:
                        continue
                    statistics[method] = stats = trial_statistics(trials, length)
                    summary.numbers[f"{case}/{noise}/{method}"] = stats
                    rows.append(_row(ADAPTIVE_CASES[case], method, len(trials), stats))
                comparison.extend(_comparison_rows(ADAPTIVE_CASES[case], noise, statistics))
                panels.append(_panel(records, case, noise))
            summary.tables.append((
                f"{noise}: err13 before the first switch (mean over the 10 steps before it), after each "
                f"switch (mean over k = s + 1 .. s + {length}), final; detections and cost",
                ["case", "method", "trials", "before 1st switch", "after each switch", "final mean",
                 "final median", "detection delay (steps; detected; by chance)", "false alarms / 100 updates",
                 "start detected", "skipped",
                 "update ms (median)"],
                rows,
            ))  # fmt: skip
        summary.tables.insert(0, (
            "Adaptive memory against the best fixed T_m (5, 10 or 20) of each switch and phase: the ratio "
            "adaptive / best fixed (the design goals: <= 0.5 after each switch at noise 0, <= 1.5 before "
            "the first switch and at the end)",
            ["case", "noise", "method", "before 1st switch", "after each switch", "final"],
            comparison,
        ))  # fmt: skip
        summary.figures.append(
            plotting.plot_band_panels(
                panels, out_dir / "adaptive_err13.png", f"err13, median ({plotting.GOAL_ERROR_UNITS})",
                ncols=len(noises), dt=SAMPLE_PERIOD,
                suptitle="Adaptive memory against fixed windows: median err13 over the trials, band 10-90 %",
            )
        )  # fmt: skip
        summary.notes.append(
            "Detection delay: per switch s, the steps from the switch to the first detection at "
            f"k = s + 1 .. s + {DETECTION_WINDOW} (mean over the switches detected, and the share detected); "
            f"a detection at k = 1 .. {START_STEPS} before the first switch is a start detection (the "
            "first estimate settling from the guess; start detected: the share of trials with one), not "
            "a false alarm; every other detection is a false alarm, counted per 100 updates after those "
            "start steps. By chance: the share a "
            f"detector would reach with false alarms alone, 1 - (1 - a)^{DETECTION_WINDOW} with a the "
            "setting's false alarms per update (taken as independent). Noise: normal on every entry, "
            "R the true variance, the noise study's P0 (1e-4, 10 on the goal position); at noise 0 each "
            "case keeps its study's filter. Update ms: the median wall time of an update (all trials, "
            "both workers busy)."
        )
        return summary


def _quick_settings(settings: dict) -> dict:
    """Adaptive settings for the quick (CI-sized) runs, whose horizons are a quarter of the
    full ones or less: a window cap scaled with them, so that it binds there too."""
    if settings.get("max_memory") is None:
        return settings
    return {**settings, "max_memory": max(2, settings["max_memory"] // 4)}


def trial_statistics(trials: list[dict], length: int) -> dict:
    """The study's figures of the trials of one setting (``length`` steps after each switch)."""
    errors = trial_series(trials)
    switches = trials[0]["switch_steps"]
    T = errors.shape[1]
    after = [float(np.nanmean(errors[:, s + 1 : s + 1 + length])) for s in switches]
    after_from_switch = [float(np.nanmean(errors[:, s : s + length])) for s in switches]
    before = (
        float(np.nanmean(errors[:, max(0, switches[0] - 10) : switches[0]])) if switches else float("nan")
    )
    delays, detected, false_alarms, updates, started = [], 0, 0, 0, 0
    start_end = min([START_STEPS, *(s - 1 for s in switches)])  # the last step of the start transient
    for record in trials:
        detections = sorted(record.get("detections", []))
        claimed = set()
        for s in switches:
            hits = [k for k in detections if s < k <= s + DETECTION_WINDOW and k not in claimed]
            if hits:
                claimed.add(hits[0])
                delays.append(hits[0] - s)
                detected += 1
        unclaimed = [k for k in detections if k not in claimed]
        started += any(k <= start_end for k in unclaimed)
        false_alarms += len([k for k in unclaimed if k > start_end])
        updates += sum(status == "updated" for status in record["status"][start_end + 1 :])
    # Step 0 makes no update (it stores the first observation), so its time is left out.
    seconds = np.concatenate([np.array(r["timing"]["update_seconds"][1:], dtype=float) for r in trials])
    skipped, attempted = skipped_updates(trials)
    # What false alarms alone would "detect": a window of DETECTION_WINDOW updates holding at
    # least one, at the setting's own false-alarm rate per update (taken as independent).
    alarm_rate = false_alarms / updates if updates else float("nan")
    return {
        "before_first_switch": before,
        "after_switch": after,
        "after_switch_from_switch_step": after_from_switch,
        "final_err13_mean": float(np.nanmean(errors[:, T - 1])),
        "final_err13_median": float(np.nanmedian(errors[:, T - 1])),
        "detection_delay_mean": float(np.mean(delays)) if delays else float("nan"),
        "detected_fraction": detected / max(1, len(switches) * len(trials)) if switches else float("nan"),
        "chance_detected_fraction": 1.0 - (1.0 - alarm_rate) ** DETECTION_WINDOW
        if switches
        else float("nan"),
        "false_alarms_per_100_steps": 100 * alarm_rate,
        "start_detection_fraction": started / max(1, len(trials)),
        "skipped_fraction": skipped / max(attempted, 1),
        "update_ms_median": 1000 * float(np.nanmedian(seconds)),
    }


def _row(title: str, method: str, trials: int, stats: dict) -> list:
    chance = stats["chance_detected_fraction"]
    chance = f"{100 * chance:.0f} %" if np.isfinite(chance) else "n/a"
    delay = (
        f"{fmt(stats['detection_delay_mean'])} ({100 * stats['detected_fraction']:.0f} %; chance {chance})"
        if np.isfinite(stats["detected_fraction"]) and _is_adaptive(method)
        else "n/a"
    )
    alarms = fmt(stats["false_alarms_per_100_steps"]) if _is_adaptive(method) else "n/a"
    start = f"{100 * stats['start_detection_fraction']:.0f} %" if _is_adaptive(method) else "n/a"
    return [
        title, method_name(method), trials, fmt(stats["before_first_switch"]),
        " / ".join(fmt(v) for v in stats["after_switch"]) or "n/a", fmt(stats["final_err13_mean"]),
        fmt(stats["final_err13_median"]), delay, alarms, start, f"{100 * stats['skipped_fraction']:.1f} %",
        f"{stats['update_ms_median']:.1f}",
    ]  # fmt: skip


def _comparison_rows(title: str, noise: str, statistics: dict) -> list[list]:
    """adaptive / best fixed T_m, per phase, for one case and noise level (a row per adaptive method)."""
    fixed = [statistics[m] for m in ("tm5", "tm10", "tm20") if m in statistics]
    if not fixed:
        return []

    def ratio(value: float, best: float) -> str:
        return fmt(value / best) if np.isfinite(value) and best > 0 else "n/a"

    rows = []
    for method, ours in statistics.items():
        if not _is_adaptive(method):
            continue
        after = [
            ratio(value, min(f["after_switch"][i] for f in fixed))
            for i, value in enumerate(ours["after_switch"])
        ]
        before = ratio(ours["before_first_switch"], min(f["before_first_switch"] for f in fixed))
        final = ratio(ours["final_err13_mean"], min(f["final_err13_mean"] for f in fixed))
        rows.append([title, noise, method_name(method), before, " / ".join(after) or "n/a", final])
    return rows


def _panel(records: dict[str, list[dict]], case: str, noise: str) -> dict:
    series = []
    for method in ADAPTIVE_METHODS:
        trials = records.get(f"{case}/{noise}/{method}")
        if not trials:
            continue
        center, low, high = band(trial_series(trials))
        series.append({"label": method_name(method), "steps": np.arange(center.shape[0]), "center": center,
                       "low": low, "high": high})  # fmt: skip
    first = next(iter(records[k] for k in records if k.startswith(f"{case}/{noise}/")))
    return {"title": f"{ADAPTIVE_CASES[case]}, {noise}", "series": series, "vlines": first[0]["switch_steps"]}
