"""Monte-Carlo studies of the paper: the parallel runner and the experiments.

The package is laid out as

- :mod:`~oip_drake.experiments.base`: what a study is made of (:class:`TrialSpec`,
  :func:`case_seeds`, the :class:`Experiment` interface, the settings the studies share);
- :mod:`~oip_drake.experiments.runner`: :func:`run_trial`, :func:`run_study` and :func:`summarize_study` (any
  :class:`concurrent.futures.Executor`, atomic trial files, resume, progress, summaries);
- :mod:`~oip_drake.experiments.summaries`: statistics and tables of the trial records;
- one module per study: :mod:`~oip_drake.experiments.noise`,
  :mod:`~oip_drake.experiments.switching` (``two-switches``, ``three-switches``),
  :mod:`~oip_drake.experiments.switch_interval`, :mod:`~oip_drake.experiments.switch_tracking`,
  :mod:`~oip_drake.experiments.memory`, :mod:`~oip_drake.experiments.timing`,
  :mod:`~oip_drake.experiments.adaptive`;
- :mod:`~oip_drake.experiments.registry`: the studies by name (a new study is one module and one
  line there).

The names below are re-exported here, so ``from oip_drake.experiments import run_study`` works.
"""

from oip_drake.experiments.base import (
    RELATIVE_SPREAD,
    SAMPLE_PERIOD,
    SHIFTING_MEMORY,
    SWITCHING_FILTER,
    Experiment,
    TrialSpec,
    case_seeds,
)
from oip_drake.experiments.noise import NOISE_LEVELS, NOISE_METHODS, REFERENCE_NOISE_FILTERS, noise_filter
from oip_drake.experiments.registry import EXPERIMENT_NAMES, EXPERIMENTS, get_experiment
from oip_drake.experiments.runner import (
    SerialExecutor,
    StudyResult,
    built_diagrams,
    compact_record,
    deterministic_part,
    process_pool,
    run_study,
    run_trial,
    summarize_study,
    trial_diagram,
    write_json_atomic,
    write_summary,
)
from oip_drake.experiments.summaries import Summary, markdown_table
from oip_drake.experiments.switch_interval import relative_goal_schedule, switch_steps

__all__ = [
    "EXPERIMENTS",
    "EXPERIMENT_NAMES",
    "NOISE_LEVELS",
    "NOISE_METHODS",
    "REFERENCE_NOISE_FILTERS",
    "RELATIVE_SPREAD",
    "SAMPLE_PERIOD",
    "SHIFTING_MEMORY",
    "SWITCHING_FILTER",
    "Experiment",
    "SerialExecutor",
    "StudyResult",
    "Summary",
    "TrialSpec",
    "built_diagrams",
    "case_seeds",
    "compact_record",
    "deterministic_part",
    "get_experiment",
    "markdown_table",
    "noise_filter",
    "process_pool",
    "relative_goal_schedule",
    "run_study",
    "run_trial",
    "summarize_study",
    "switch_steps",
    "trial_diagram",
    "write_json_atomic",
    "write_summary",
]
