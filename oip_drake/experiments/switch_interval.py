"""The study ``switch-interval``: the after-switch error against the switch interval Delta."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from oip_drake.experiments.base import (
    SAMPLE_PERIOD,
    Experiment,
    TrialSpec,
    case_seeds,
    method_memory,
    switching_scenario,
)
from oip_drake.experiments.summaries import (
    Summary,
    band,
    fmt,
    method_label,
    segment_means,
    skipped_updates,
    trial_series,
)
from oip_drake.scenarios import Scenario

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

    The agent is simulated as the diagram's agent behaves (:func:`oip_drake.agent.next_plan` with
    the agent's tolerances, here warm-started from the previous plan): it plans at step 0 and
    re-plans at each switch from its state then, over the remaining horizon; the next goal is
    drawn from its position at that switch.
    """
    from oip_drake.agent import AGENT_SOLVER_OPTIONS, next_plan, step_agent
    from oip_drake.ocp import NewtonOCPSolver

    model = scenario.model_instance()
    theta = scenario.true_theta_array(model)
    solver = NewtonOCPSolver(model, scenario.dt, AGENT_SOLVER_OPTIONS)
    state = scenario.initial_state_array(model)
    positions = list(model.position_state_indices)
    switches = sorted(set(steps))
    schedule: list[tuple[int, tuple[float, float, float]]] = []
    current = None
    for k in range(scenario.horizon):
        goal = None
        if k == 0 or k in switches:
            angle = rng.uniform(-math.pi, math.pi)
            x, y = state[positions[0]], state[positions[1]]
            position = (float(x + distance * math.cos(angle)), float(y + distance * math.sin(angle)), 1.0)
            schedule.append((k, position))
            if k >= (switches[-1] if switches else 0):
                break
            goal = model.goal_from_position(position)
        current = next_plan(solver, theta, scenario.horizon, k, state, goal, current, warm_start=True)
        state = step_agent(solver, theta, state, current)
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
    probe = switching_scenario("probe", horizon, None, [(0, (0.0, 0.0, 1.0))], guess_seed)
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
        return switching_scenario(
            f"switch-interval-{delta}-{method}", horizon, method_memory(method), schedule, guess_seed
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
                errors = trial_series(trials)
                per_method[method] = segment_means(errors, switch_steps(delta, horizon, first), delta)
                means[method].append(float(np.nanmean(per_method[method])))
            wins = float(np.mean(per_method["shifting"] < per_method["ocil"]))
            skipped = {m: skipped_updates(records[f"delta-{delta}-{m}"]) for m in ("shifting", "ocil")}
            rows.append([
                delta, len(switch_steps(delta, horizon, first)), len(per_method["shifting"]),
                fmt(np.nanmean(per_method["shifting"])), fmt(np.nanmean(per_method["ocil"])),
                fmt(np.nanmedian(per_method["shifting"])), fmt(np.nanmedian(per_method["ocil"])),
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
                list(deltas), {method_label(m): v for m, v in means.items()},
                out_dir / "switch_interval_error.png",
                xlabel="switch interval Delta (steps)",
                ylabel=f"err13 ({plotting.GOAL_ERROR_UNITS})",
                title="Mean err13 over the Delta steps after each switch",
            )
        )  # fmt: skip
        shown = [d for d in deltas if d in ((4, 6) if quick else (20, 30))]
        for delta in shown:
            series = []
            for method in ("shifting", "ocil"):
                center, low, high = band(trial_series(records[f"delta-{delta}-{method}"]))
                series.append({"label": method_label(method), "steps": np.arange(horizon), "center": center,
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
