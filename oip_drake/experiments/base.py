"""What a study is made of: its trials, their random cases, and the :class:`Experiment` interface.

A study runs ``trials`` random cases of every *setting* of an experiment (a noise level, a
method, a switch interval ...). A trial is a :class:`TrialSpec`; its scenario is a pure function
of (experiment, setting, trial index, base seed, quick), so any trial can be rebuilt and re-run
alone. Within one trial index every setting shares the same random case (:func:`case_seeds`:
goal, start velocity, initial guess and noise seeds), so methods are compared on identical noise
and initial guesses. A study is a subclass of :class:`Experiment` in its own module, listed in
:mod:`oip_drake.experiments.registry`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from oip_drake.experiments.summaries import Summary
from oip_drake.scenarios import Scenario

#: The estimator's sample period (s), against which the update times are compared.
SAMPLE_PERIOD = 0.15

#: T_m of the shifting horizon in every study.
SHIFTING_MEMORY = 10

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


def filter_values(P0: float, goal_factor: float, R: float) -> dict:
    """A scenario's ``filter`` entry: ``P0`` on the parameters and weights, ``P0 * goal_factor`` on
    the goal position, measurement variance ``R``, no process noise, the floor 1e-8."""
    return {"P0": P0, "P0_goal_position": P0 * goal_factor, "R": R, "Q": 0.0, "floor": 1e-8}


#: The switching studies: noise 0 with the filter of the reference scenarios, +-25 % guesses.
SWITCHING_FILTER = filter_values(1e-7, 1e3, 1e-7)
RELATIVE_SPREAD = 0.25


def switching_scenario(
    name: str, horizon: int, memory: int | None, schedule: Sequence, guess_seed: int
) -> Scenario:
    """A switching-study scenario: noise 0, the switching-run filter, +-25 % non-goal guesses.

    Args:
        name: the scenario's name.
        horizon: T in steps.
        memory: T_m in steps, or None for the full horizon.
        schedule: (step, goal position) pairs.
        guess_seed: the seed of the initial guess's random spread.
    """
    return Scenario(
        name=name,
        horizon=horizon,
        memory=memory,
        goal_schedule=[{"step": step, "goal": list(goal)} for step, goal in schedule],
        noise={"kind": "normal", "sigma": 0.0, "seed": 0},
        initial_guess={"relative_spread": RELATIVE_SPREAD, "seed": guess_seed},
        filter=SWITCHING_FILTER,
    )


def method_memory(method: str) -> int | None:
    """The memory T_m of a study's ``method``: None (the full horizon) for "ocil", else
    :data:`SHIFTING_MEMORY`."""
    return None if method == "ocil" else SHIFTING_MEMORY


def scaled(step: int, quick: bool, factor: float = 0.25) -> int:
    """``step`` of the full-size study, or with ``quick`` that step times ``factor`` (at least 1)."""
    return max(1, round(step * factor)) if quick else step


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
