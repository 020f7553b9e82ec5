"""The studies by name. A new study is a module with an :class:`~oip_drake.experiments.base.Experiment`
subclass and one line in :data:`EXPERIMENTS`."""

from __future__ import annotations

from collections.abc import Callable

from oip_drake.experiments.adaptive import AdaptiveExperiment
from oip_drake.experiments.base import Experiment
from oip_drake.experiments.memory import MemoryExperiment
from oip_drake.experiments.noise import NoiseExperiment
from oip_drake.experiments.switch_interval import SwitchIntervalExperiment
from oip_drake.experiments.switch_tracking import SwitchTrackingExperiment
from oip_drake.experiments.switching import ThreeSwitchesExperiment, TwoSwitchesExperiment
from oip_drake.experiments.timing import TimingExperiment

#: The studies by name, in the order of the docs (docs/studies.md).
EXPERIMENTS: dict[str, Callable[[], Experiment]] = {
    "noise": NoiseExperiment,
    "two-switches": TwoSwitchesExperiment,
    "three-switches": ThreeSwitchesExperiment,
    "switch-interval": SwitchIntervalExperiment,
    "switch-tracking": SwitchTrackingExperiment,
    "memory": MemoryExperiment,
    "timing": TimingExperiment,
    "adaptive": AdaptiveExperiment,
}

#: The experiments' names, in the order of :data:`EXPERIMENTS`.
EXPERIMENT_NAMES = tuple(EXPERIMENTS)


def get_experiment(name: str) -> Experiment:
    """The experiment called ``name`` (one of :data:`EXPERIMENT_NAMES`)."""
    if name not in EXPERIMENTS:
        raise ValueError(f"experiment: unknown experiment {name!r} (known: {', '.join(EXPERIMENT_NAMES)})")
    return EXPERIMENTS[name]()
