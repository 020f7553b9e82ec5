"""The parallel runner of the studies: trials as tasks of any executor, atomic trial files, resume.

Each task (setting, trial index) is one simulation through the Drake diagram
(:func:`oip_drake.diagrams.simulate`). The trials of a setting share one structure, so each
process builds that diagram once and gives every trial a fresh Context with the trial's
parameters (:func:`trial_diagram`); the results equal those of a diagram built per trial, bit for
bit. On ``resume`` a stored trial is reused only when its scenario dict and its estimator
settings (:func:`estimator_settings`) equal those its spec gives now; otherwise it runs again.

The runner (:func:`run_study`) submits the tasks to any :class:`concurrent.futures.Executor`
(default: a process pool of one spawned worker per available core, :func:`available_cores`, one
BLAS thread each), writes
each finished trial atomically to ``OUT/trials/<setting>/<index>.json``, prints a progress line
on stderr, and at the end writes the experiment's figures and summary table (``summary.json``,
``summary.md``) into ``OUT``. Serial and parallel runs give identical trial files apart from
their ``timing`` entries (wall-clock measurements).
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import hashlib
import json
import math
import multiprocessing
import os
import sys
import threading
import time
import weakref
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from oip_drake.adaptive_memory import AdaptiveMemory
from oip_drake.experiments.base import Experiment, TrialSpec
from oip_drake.experiments.registry import get_experiment
from oip_drake.experiments.summaries import Summary, markdown_table
from oip_drake.outputs import replaced_atomically
from oip_drake.plain_json import plain
from oip_drake.progress import Progress, duration
from oip_drake.scenarios import Scenario

if TYPE_CHECKING:
    from oip_drake.diagrams import SimulationResults


_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


# --- compact per-trial records --------------------------------------------------------------------


def _as_stored(data: Any) -> Any:
    """``data`` as a trial file holds it after a JSON round trip (tuples become lists)."""
    return json.loads(json.dumps(data, allow_nan=False))


#: Modules that only present results (tables, figures, the command line, the benchmark): a change
#: in them keeps the stored trials (:func:`code_fingerprint`).
PRESENTATION_MODULES = frozenset({
    "bench.py", "bench_options.py", "cli.py", "diagram_files.py", "meshcat_recording.py", "outputs.py",
    "plotting.py",
    "experiments/summaries.py",
})  # fmt: skip


@functools.cache
def code_fingerprint() -> str:
    """A digest of the source of every module of the package that can change a trial's record
    (all but :data:`PRESENTATION_MODULES`; line endings normalised). Stored in each record, so
    that resume runs again what another version of the code made, e.g. after an upgrade."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        relative = path.relative_to(root).as_posix()
        if relative in PRESENTATION_MODULES:
            continue
        digest.update(relative.encode() + b"\0" + path.read_bytes().replace(b"\r\n", b"\n") + b"\0")
    return digest.hexdigest()[:16]


def estimator_settings(scenario: Scenario) -> dict:
    """What a trial's results depend on besides its scenario dict: adaptive memory's full
    settings (a scenario says only "adaptive" for the defaults, which may change), the
    estimator's solver options, the retries of a failed solve, the relative floor and the
    goal's random walk in use (a scenario may leave them to their defaults), the start-state
    settings a scenario may leave to their defaults (the start-state hypotheses' steps, margin
    and variance threshold, the re-anchoring inflation, the unmeasured entries' prior) and the
    code's :func:`code_fingerprint`. Stored in each record and compared on resume."""
    from oip_drake.estimator import (
        ESTIMATOR_SOLVER_OPTIONS,
        FAILED_SOLVE_RETRIES,
        HYPOTHESIS_LOG_LIKELIHOOD_MARGIN,
        resolved_goal_random_walk,
        resolved_relative_floor,
        resolved_unmeasured_variance,
    )

    memory = scenario.memory
    relative_floor = resolved_relative_floor(scenario.filter.relative_floor, scenario.residual_convention)
    model = scenario.model_instance()
    settings = scenario.filter_settings(model)
    return _as_stored({
        "memory": memory.to_dict() if isinstance(memory, AdaptiveMemory) else memory,
        "solver_options": asdict(ESTIMATOR_SOLVER_OPTIONS),
        "failed_solve_retries": FAILED_SOLVE_RETRIES,
        "relative_floor": relative_floor,
        "goal_random_walk": resolved_goal_random_walk(
            settings.goal_random_walk, model, memory, scenario.horizon, scenario.residual_convention,
            scenario.start_state,
        ),
        "start_state": {
            "hypothesis_steps": settings.start_hypothesis_steps,
            "hypothesis_margin": HYPOTHESIS_LOG_LIKELIHOOD_MARGIN,
            "half_turn_variance": getattr(model, "HALF_TURN_VARIANCE", None),
            "reanchor_inflation": settings.reanchor_inflation,
            "unmeasured_start_variance": resolved_unmeasured_variance(
                settings.unmeasured_start_variance, model.unmeasured_start_variance()
            ).tolist(),
        },
        "code": code_fingerprint(),
    })  # fmt: skip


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
        "estimator_settings": estimator_settings(results.scenario),
        "switch_steps": [step for step, _ in results.scenario.goal_schedule[1:]],
        "goal_error": plain(results.goal_error),
        "goal_position_error": plain(results.goal_position_error),
        "final_goal_estimate": plain(results.goal_estimate[-1]),
        "status": list(results.status),
        "detections": [detection["step"] for detection in results.detections],
    }
    if trajectory:
        record["trajectory"] = {
            "true_state": plain(results.true_state[:, positions]),
            "observation": plain(results.observation[:, positions]),
            "goal_estimate": plain(results.goal_estimate[:, goal_positions]),
            "true_goal": plain(results.true_goal[:, goal_positions]),
            "predicted": {
                str(k): plain(v[:, positions]) for k, v in sorted(results.predicted_trajectories.items())
            },
        }
    record["timing"] = {
        "update_seconds": plain(results.update_seconds),
        **{name: plain(values) for name, values in results.timings.items()},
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


class SourceChangedError(RuntimeError):
    """The package's source changed while a study ran: its trials would mix two versions."""


def run_trial(spec: TrialSpec, reuse_diagram: bool = True, code: str | None = None) -> dict:
    """Builds the scenario of trial ``spec``, simulates it through the Drake diagram, returns its record.

    With ``reuse_diagram`` (the default) the diagram of the trial's setting is built once per
    process (:func:`trial_diagram`); without it, a diagram is built for this trial alone.
    ``code``: the :func:`code_fingerprint` the study started with; a process whose own differs
    (the source was edited after the study started) raises :class:`SourceChangedError` rather
    than store results of one version under the other's fingerprint.
    """
    from oip_drake.agent import AgentPlanError
    from oip_drake.diagrams import simulate
    from oip_drake.estimator import ESTIMATOR_SOLVER_OPTIONS

    if code is not None and code != code_fingerprint():
        raise SourceChangedError(
            f"the package's source changed after the study started (code fingerprint {code}, now "
            f"{code_fingerprint()}); run the study again (--resume keeps the trials made before)"
        )

    experiment = get_experiment(spec.experiment)
    start = time.perf_counter()
    scenario = experiment.scenario(spec)
    keep = spec.index < experiment.trajectory_trials
    snapshots = experiment.snapshot_steps(scenario) if keep else ()
    try:
        if reuse_diagram:
            results = simulate(scenario, snapshot_steps=snapshots, handles=trial_diagram(scenario))
        else:
            results = simulate(scenario, snapshot_steps=snapshots, solver_options=ESTIMATOR_SOLVER_OPTIONS)
    except AgentPlanError as error:
        # The agent's failure says the step and goal, not which of the study's cases it was.
        raise AgentPlanError(
            f"{spec.experiment} trial {spec.setting}/{spec.index} (base seed {spec.base_seed}"
            f"{', quick' if spec.quick else ''}): {error}"
        ) from error
    record = compact_record(spec, results, trajectory=keep)
    record["timing"]["wall_seconds"] = time.perf_counter() - start
    return record


def deterministic_part(record: dict) -> dict:
    """The record without its wall-clock ``timing`` entry (equal across serial and parallel runs)."""
    return {key: value for key, value in record.items() if key != "timing"}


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
    """A pool of ``workers`` spawned processes, each with one BLAS / OpenMP thread.

    Each worker ends itself once the process that made the pool is gone, so a study killed with
    SIGKILL (which the runner cannot catch) leaves no workers behind running its trials.
    """
    return _ThreadLimitedPool(workers)


class _ThreadLimitedPool(cf.ProcessPoolExecutor):
    """A spawning ProcessPoolExecutor whose workers start with one BLAS / OpenMP thread.

    A spawned process takes its environment from this one when it starts, before it loads
    numpy, and the pool spawns workers on demand, up to its shutdown: so the thread variables
    are set here while any such pool is alive (from the first one's creation to the last one's
    shutdown, or its garbage collection), then restored. A variable the caller has changed
    meanwhile is left as it is (one the caller set to "1" itself cannot be told apart).
    """

    def __init__(self, workers: int):
        _limit_threads()
        self._release_threads = weakref.finalize(self, _release_threads)
        try:
            super().__init__(
                max_workers=workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_exit_with_parent,
            )
        except BaseException:
            self._release_threads()
            raise

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        try:
            super().shutdown(wait=wait, cancel_futures=cancel_futures)
        finally:
            self._release_threads()  # once per pool: a finalizer runs at most once


#: The live thread-limited pools and the caller's values of the thread variables before the
#: first of them.
_thread_limit = {"pools": 0, "saved": {}}
_thread_limit_lock = threading.Lock()


def _limit_threads() -> None:
    with _thread_limit_lock:
        if _thread_limit["pools"] == 0:
            _thread_limit["saved"] = {variable: os.environ.get(variable) for variable in _THREAD_VARIABLES}
            os.environ.update(dict.fromkeys(_THREAD_VARIABLES, "1"))
        _thread_limit["pools"] += 1


def _release_threads() -> None:
    with _thread_limit_lock:
        _thread_limit["pools"] -= 1
        if _thread_limit["pools"]:
            return
        for variable, value in _thread_limit["saved"].items():
            if os.environ.get(variable) != "1":
                continue  # changed by the caller since: theirs now
            if value is None:
                del os.environ[variable]
            else:
                os.environ[variable] = value


def _exit_with_parent(poll_seconds: float = 1.0) -> None:
    """Worker initializer: a daemon thread ends this process once the process that started it
    is gone (the worker is then re-parented, and ``os.getppid`` changes). The parent is read
    here, in the worker, so this holds for any start method (with a fork server, the server is
    the parent, and it ends with the main process). A worker writes no files (the runner writes
    the trial files), so nothing is lost by ``os._exit``."""
    parent_pid = os.getppid()

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_seconds)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def write_json_atomic(path: Path, data: Any) -> Path:
    """Writes ``data`` as JSON to ``path`` via a temporary file and ``os.replace``."""
    with replaced_atomically(path) as temporary, open(temporary, "w", encoding="utf-8") as stream:
        json.dump(data, stream, allow_nan=False)
    return path


#: Why a stored trial file is not reused (:func:`_load_trial`), as the resume's message says it
#: (of one file; "was" becomes "were" for several).
_NOT_REUSED = {
    "unreadable": "was unreadable (truncated, or not a trial record)",
    "other trial": "was of another study, setting, trial or seed",
    "other settings": "was made with other settings (scenario or estimator settings)",
}


def _load_trial(
    path: Path, spec: TrialSpec, experiment: Experiment, other_code: bool = False
) -> tuple[dict | None, str | None]:
    """The stored record of ``spec`` if ``path`` holds a readable one made with the settings
    ``spec`` gives now (its scenario dict and :func:`estimator_settings`), else None; and why it
    is not reused (a key of :data:`_NOT_REUSED`; None when it is). With ``other_code``, a record
    that differs only in the code fingerprint is returned too, with the reason "other code"
    (without, that is "other settings")."""
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None, "unreadable"
    if not isinstance(record, dict):
        return None, "unreadable"
    keys = ("experiment", "setting", "index", "base_seed", "quick")
    if any(record.get(key) != getattr(spec, key) for key in keys):
        return None, "other trial"
    scenario = experiment.scenario(spec)
    if record.get("scenario") != _as_stored(scenario.to_dict()):
        return None, "other settings"
    made, now = record.get("estimator_settings"), estimator_settings(scenario)
    if made == now:
        return record, None
    if other_code and isinstance(made, dict) and {**made, "code": now["code"]} == now:
        return record, "other code"
    return None, "other settings"


def _study_words(identity: dict) -> str:
    """A study's identity (experiment, base seed, quick) in words, as the command line sets it."""
    words = f"the {identity.get('experiment')!r} study with --seed {identity.get('base_seed')}"
    return words + (" (a scaled-down test run)" if identity.get("quick") else "")


def _readable_study(out: Path, study_path: Path) -> dict | None:
    """The identity of the one study ``out`` holds (:func:`_stored_study`), for a message; None
    where that is not known: no study file or records that tell it, records of several studies,
    or a study file without the identity."""
    try:
        stored = _stored_study(out, study_path)
    except ValueError:
        return None
    if stored is None or any(stored.get(key) is None for key in ("experiment", "base_seed")):
        return None
    return stored


def _stored_study(out: Path, study_path: Path) -> dict | None:
    """What study ``out`` holds: its ``study.json``, or where that is missing or unreadable, the
    identity (experiment, base seed, quick) its trial records share; None when neither tells.
    Raises ValueError when the records are of several studies."""
    try:
        stored = json.loads(study_path.read_text(encoding="utf-8"))
        if isinstance(stored, dict):
            return stored
    except (OSError, ValueError):
        pass
    identities = set()
    keys = ("experiment", "base_seed", "quick")
    for path in finished_trial_files(out):
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(record, dict) and all(key in record for key in keys):
            identities.add(tuple(record[key] for key in keys))
    if len(identities) > 1:
        several = sorted(identities, key=repr)
        raise ValueError(f"--resume: {out} holds the trials of several studies {several}; cannot resume it")
    if identities:
        experiment, base_seed, quick = identities.pop()
        return {"experiment": experiment, "base_seed": base_seed, "quick": quick}
    return None


@dataclass
class StudyResult:
    """What :func:`run_study` (or :func:`summarize_study`) produced.

    Args:
        out_dir: the study's folder.
        records: setting -> the trial records.
        computed: trials computed by this run.
        resumed: trials kept from an earlier run.
        wall_seconds: the study's wall time (s): this run's plus the earlier runs' it resumed;
            a run that computes no trial adds nothing.
        summary: the tables, notes and figures written.
        earlier_seconds: the part of ``wall_seconds`` that earlier runs of the folder took
            (0 without ``resume`` or a stored study).
    """

    out_dir: Path
    records: dict[str, list[dict]]
    computed: int
    resumed: int
    wall_seconds: float
    summary: Summary
    earlier_seconds: float = 0.0


#: The most trials per setting a study runs (its task list is made up front).
MAX_TRIALS = 100_000


def _positive_int(value: Any, name: str, largest: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
    if largest is not None and value > largest:
        raise ValueError(f"{name}: expected at most {largest}, got {value!r}")
    return int(value)


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system tells it, e.g. under
    ``taskset`` or a container's CPU set), else ``os.cpu_count()``."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):
        return os.cpu_count() or 1


#: How often (s) a running study writes its wall time so far into ``study.json``, so that a run
#: killed outright (kill -9, a lost machine), which cannot write it at the end, keeps most of it.
WALL_CHECKPOINT_SECONDS = 30.0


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
    :func:`available_cores`) spawned processes, or this process when ``workers == 1``. Each finished
    trial is written to ``out_dir/trials/`` as it completes. ``resume`` keeps the trial files of
    a previous run of the same study (same experiment, base seed and size) and computes only the
    missing ones; without it an ``out_dir`` that already holds trial files is an error.

    ``base_seed`` seeds every trial's random case (trial i uses (base_seed, i)); ``quick`` runs a
    scaled-down study (for tests); ``progress`` prints a progress line to stderr; at most
    ``max_in_flight`` tasks are submitted at a time (default: two per worker of the own pool, all
    at once on a given executor).
    """
    experiment = get_experiment(name)
    trials = _positive_int(trials, "trials", MAX_TRIALS)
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
            stored = _readable_study(out, study_path)
            if stored is None:
                raise ValueError(f"--out: {out} already holds trial files; choose another folder")
            if all(stored.get(key) == value for key, value in meta.items()):
                raise ValueError(
                    f"--out: {out} already holds {_study_words(stored)}; pass --resume to continue it "
                    "or choose another folder"
                )
            raise ValueError(f"--out: {out} already holds {_study_words(stored)}; choose another folder")
        stored = _stored_study(out, study_path)
        if stored is None:
            stored = dict(meta)
        if any(stored.get(key) != value for key, value in meta.items()):
            raise ValueError(
                f"--resume: {out} holds {_study_words(stored)}, not {_study_words(meta)}; choose "
                "another folder"
            )
        previous_seconds = float(stored.get("wall_seconds", 0.0))
        beyond = _trials_beyond(out, experiment.settings(quick), trials)
        if beyond:
            count, largest = len(beyond), max(beyond) + 1
            print(
                f"{name}: the folder holds {count} stored trial{'s' * (count > 1)} beyond the first "
                f"{trials} per setting; this run summarises the first {trials} (the others' files "
                f"stay, and a resume with --trials {largest} uses them again)",
                file=sys.stderr,
            )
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
    not_reused = dict.fromkeys(_NOT_REUSED, 0)
    for spec in specs:
        path = out / spec.relative_path
        record = None
        if resume and path.exists():
            record, reason = _load_trial(path, spec, experiment)
            if reason is not None:
                not_reused[reason] += 1
        if record is None:
            pending.append(spec)
        else:
            records[(spec.setting, spec.index)] = record
    resumed = len(records)
    for reason, count in not_reused.items():
        if count:
            what = _NOT_REUSED[reason] if count == 1 else _NOT_REUSED[reason].replace("was", "were", 1)
            again = "it runs again" if count == 1 else "they run again"
            print(f"{name}: {count} stored trial{'s' * (count > 1)} {what}; {again}", file=sys.stderr)
    code = code_fingerprint()  # the source this study runs; a worker that loads another refuses

    own_executor = executor is None
    if own_executor:
        count = workers or available_cores()
        executor = SerialExecutor() if count == 1 else process_pool(count)
        if max_in_flight is None and count > 1:
            max_in_flight = 2 * count
    if isinstance(executor, SerialExecutor):
        max_in_flight = 1
    meter = Progress(name, len(pending), "trials", resumed) if progress else None
    last_checkpoint = start

    def checkpoint() -> None:
        """Best effort: a failed write (a full disk) must not stop the study or lose its trials."""
        nonlocal last_checkpoint
        now = time.monotonic()
        if now - last_checkpoint >= WALL_CHECKPOINT_SECONDS:
            last_checkpoint = now
            try:
                write_json_atomic(
                    study_path, {**meta, "trials": trials, "wall_seconds": previous_seconds + now - start}
                )
            except OSError:
                pass

    try:
        _run_pending(
            executor, pending, out, records, meter, max_in_flight or len(pending) or 1, code, checkpoint
        )
    finally:
        if own_executor:
            executor.shutdown(wait=True, cancel_futures=True)
        write_json_atomic(
            study_path,
            {**meta, "trials": trials, "wall_seconds": previous_seconds + _elapsed(start, pending)},
        )
    by_setting = {
        setting: [records[(setting, index)] for index in range(trials)]
        for setting in experiment.settings(quick)
    }
    summary = experiment.summarize(by_setting, out, quick)
    wall = previous_seconds + _elapsed(start, pending)
    write_summary(experiment, summary, out, trials=trials, base_seed=base_seed, quick=quick, wall=wall)
    write_json_atomic(study_path, {**meta, "trials": trials, "wall_seconds": wall})
    return StudyResult(out, by_setting, len(pending), resumed, wall, summary, previous_seconds)


def summarize_study(
    name: str,
    out_dir: str | os.PathLike,
    trials: int | None = None,
    *,
    base_seed: int | None = None,
    quick: bool | None = None,
) -> StudyResult:
    """Writes the summary, tables and figures of study ``name`` from the trial records stored in
    ``out_dir``, running no trial: also for a study still running or stopped part way, and for
    records made by another version of the code (whose summary may have changed), which
    ``run_study(..., resume=True)`` would compute again.

    Summarises the first ``trials`` trials of every setting (default: the number the study file
    names, the last run's; without a study file, as many as are stored), or fewer where not
    every setting has them yet: the leading trial indices whose records every setting has. Such a
    partial summary goes into ``out_dir/partial/``, so that it never replaces the study's own. A
    record that is unreadable or of another trial, and one made with another scenario or other
    estimator settings than this version gives (the study changed), is refused: a resume would
    run it again. One made by other code is used, and the summary says how many. ``base_seed``
    and ``quick``, when given, must be the stored study's (as for a resume).
    """
    experiment = get_experiment(name)
    out = Path(out_dir)
    study_path = out / "study.json"
    try:
        stored = _stored_study(out, study_path)
    except ValueError:
        raise ValueError(
            f"--out: {out} holds the trials of several studies; summarise each in its own folder"
        ) from None
    if stored is None:
        raise ValueError(f"--out: {out} holds no study (no study.json and no trial records)")
    expected = {"experiment": name, "base_seed": base_seed, "quick": quick}
    if any(value is not None and stored.get(key) != value for key, value in expected.items()):
        given = {key: value for key, value in expected.items() if value is not None}
        raise ValueError(
            f"--out: {out} holds {_study_words(stored)}, not {_study_words({**stored, **given})}"
        )
    base_seed, quick = int(stored.get("base_seed", 0)), bool(stored.get("quick", False))
    settings = experiment.settings(quick)
    if trials is not None:
        wanted = _positive_int(trials, "trials", MAX_TRIALS)
    elif "trials" in stored:
        wanted = int(stored["trials"])
    else:
        wanted = max(_trials_beyond(out, settings, 0), default=-1) + 1
    by_setting: dict[str, list[dict]] = {setting: [] for setting in settings}
    other_code = 0
    for index in range(wanted):
        row = []
        for setting in settings:
            spec = TrialSpec(name, setting, index, base_seed, quick)
            path = out / spec.relative_path
            if not path.exists():
                break
            record, reason = _load_trial(path, spec, experiment, other_code=True)
            if reason == "other code":
                other_code += 1
            elif reason == "other settings":
                raise ValueError(
                    f"--out: {path} was made with another scenario or other estimator settings than "
                    f"this version's {name!r} study gives (the study changed); --resume runs it again"
                )
            elif reason is not None:
                raise ValueError(f"--out: {path} {_NOT_REUSED[reason]}; --resume runs it again")
            row.append(record)
        if len(row) < len(settings):
            break
        for setting, record in zip(settings, row, strict=True):
            by_setting[setting].append(record)
    count = len(by_setting[settings[0]])
    if count == 0:
        raise ValueError(f"--out: {out} holds no trial 0 of every setting of the {name!r} study yet")
    target = out
    if count < wanted:
        target = out / "partial"
        target.mkdir(exist_ok=True)
        print(
            f"{name}: summarising the first {count} trial{'s' * (count > 1)} per setting of {wanted} "
            f"(the later ones are not stored for every setting yet) into {target}",
            file=sys.stderr,
        )
    try:
        summary = experiment.summarize(by_setting, target, quick)
    except (KeyError, IndexError, TypeError) as error:
        if not other_code:
            raise
        raise ValueError(
            f"--out: the trials made by another version of the code lack what this version's "
            f"summary reads ({type(error).__name__}: {error}); --resume runs them again"
        ) from error
    if other_code:
        summary.notes.append(
            f"{other_code} of these {count * len(settings)} trials were made by another version of the "
            "code than the one that wrote this summary."
        )
    wall = float(stored.get("wall_seconds", 0.0))
    if "wall_seconds" not in stored:
        summary.notes.append("The study's wall time is not known (its folder holds no study.json).")
    write_summary(experiment, summary, target, trials=count, base_seed=base_seed, quick=quick, wall=wall)
    return StudyResult(target, by_setting, 0, count * len(settings), wall, summary, wall)


def finished_trial_files(out_dir: str | os.PathLike) -> list[Path]:
    """The trial records stored in the study folder ``out_dir`` (``trials/<setting>/<index>.json``;
    a setting's name may hold "/"), whichever run wrote them."""
    return sorted((Path(out_dir) / "trials").rglob("*.json"))


def _trials_beyond(out: Path, settings: tuple[str, ...], trials: int) -> list[int]:
    """The indices (>= ``trials``) of the trial records stored in ``out`` for ``settings``."""
    indices = []
    for setting in settings:
        for path in (out / "trials" / setting).glob("*.json"):
            if path.stem.isdigit() and int(path.stem) >= trials:
                indices.append(int(path.stem))
    return indices


def _elapsed(start: float, pending: list) -> float:
    """The seconds this run adds to the study's wall time: none when it computed no trial (a
    resume that only redraws the summary), so the summary keeps the time of the computing runs."""
    return time.monotonic() - start if pending else 0.0


def _run_pending(
    executor, pending, out, records, meter, window: int, code: str | None = None, stored=None
) -> None:
    """Runs the ``pending`` trials, at most ``window`` at a time, writing each record as it
    finishes; ``stored()`` is called after each (the wall-time checkpoint)."""
    queue = list(reversed(pending))
    running: dict[cf.Future, TrialSpec] = {}

    def store(future: cf.Future) -> None:
        spec = running.pop(future)
        record = future.result()
        write_json_atomic(out / spec.relative_path, record)
        records[(spec.setting, spec.index)] = record
        if meter is not None:
            meter.update()
        if stored is not None:
            stored()

    try:
        while queue or running:
            while queue and len(running) < window:
                spec = queue.pop()
                running[executor.submit(run_trial, spec, code=code)] = spec
            done, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
            for future in done:
                store(future)
    except BaseException:
        # Interrupted (Ctrl-C, kill) or a trial failed: the trials not started are cancelled;
        # those running finish anyway (the pool's shutdown waits for them; workers that got the
        # signal too fail at once), so what they finish is written, not thrown away. Further
        # interrupts do not stop that wait (kill -9 does; the workers then end themselves).
        for future in list(running):
            if future.cancel():
                running.pop(future)
        if running:
            print(f"\n{len(running)} running trial(s) finish first; kill -9 stops at once", file=sys.stderr)
        while running:
            try:
                for future in cf.as_completed(list(running)):
                    if future.exception() is None:
                        store(future)
                    else:
                        running.pop(future)
            except (KeyboardInterrupt, SystemExit):
                continue
        raise
    finally:
        if meter is not None:
            meter.finish()  # ends a terminal line also when the study stops early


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
        + f", wall time {duration(wall)}.",
        "",
    ]
    for title, headers, rows in summary.tables:
        lines += [f"{title}:", "", markdown_table(headers, rows)]
    lines += [note + "\n" for note in summary.notes]
    lines += [f"![{path.stem}]({path.name})" for path in summary.figures]
    md_path = out / "summary.md"
    with replaced_atomically(md_path) as temporary:
        temporary.write_text("\n".join(lines) + "\n", encoding="utf-8")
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
