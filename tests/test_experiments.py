"""The Monte-Carlo runner and the experiments (CI-sized: the hidden ``--quick`` size)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from oip_drake.agent import simulate_agent
from oip_drake.cli import main
from oip_drake.experiments import (
    EXPERIMENT_NAMES,
    SerialExecutor,
    TrialSpec,
    built_diagrams,
    case_seeds,
    deterministic_part,
    get_experiment,
    run_study,
    run_trial,
    summarize_study,
)
from oip_drake.models import get_model
from oip_drake.start_boost import StartProcessBoost


def _trial_files(out: Path) -> dict[str, Path]:
    return {str(path.relative_to(out)): path for path in sorted((out / "trials").rglob("*.json"))}


def _deterministic(path: Path) -> str:
    return json.dumps(deterministic_part(json.loads(path.read_text())), sort_keys=True)


class CountingExecutor(SerialExecutor):
    """Runs tasks in-process; counts them and simulates an interruption after ``stop_after``."""

    def __init__(self, stop_after=None):
        self.submitted = []
        self.stop_after = stop_after

    def submit(self, fn, /, *args, **kwargs):
        if self.stop_after is not None and len(self.submitted) >= self.stop_after:
            raise KeyboardInterrupt
        self.submitted.append(args[0])
        return super().submit(fn, *args, **kwargs)


def test_serial_and_parallel_runs_give_identical_trials(tmp_path):
    serial = run_study("two-switches", 2, tmp_path / "serial", workers=1, quick=True, progress=False)
    parallel = run_study("two-switches", 2, tmp_path / "parallel", workers=2, quick=True, progress=False)
    assert serial.computed == parallel.computed == 4
    serial_files, parallel_files = _trial_files(tmp_path / "serial"), _trial_files(tmp_path / "parallel")
    assert list(serial_files) == list(parallel_files) and len(serial_files) == 4
    for name, path in serial_files.items():
        assert _deterministic(path) == _deterministic(parallel_files[name]), name
    # The two methods see the same initial guess; different trials see different ones.
    record = json.loads(serial_files["trials/ocil/0000.json"].read_text())
    twin = json.loads(serial_files["trials/shifting/0000.json"].read_text())
    other = json.loads(serial_files["trials/shifting/0001.json"].read_text())
    assert record["scenario"]["initial_guess"] == twin["scenario"]["initial_guess"]
    assert record["scenario"]["initial_guess"] != other["scenario"]["initial_guess"]
    assert record["scenario"]["memory"] is None and twin["scenario"]["memory"] == 10
    assert (tmp_path / "serial" / "summary.md").read_text().split("wall time")[0] == (
        tmp_path / "parallel" / "summary.md"
    ).read_text().split("wall time")[0]


def test_the_process_pool_gives_its_workers_one_thread_and_restores_the_callers_environment(monkeypatch):
    """The workers start with one BLAS / OpenMP thread, also those a pool spawns late, while
    another pool has shut down; the caller's own values (one set, one absent, one changed while
    the pools ran) are what they were, or what the caller made them, once the last pool is shut
    down or collected."""
    import gc
    import os

    from oip_drake.experiments.runner import process_pool

    names = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "3")
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "2")
    first, second = process_pool(1), process_pool(2)
    try:
        assert [first.submit(os.getenv, name).result(timeout=120) for name in names] == ["1"] * 3
        assert second.submit(os.getenv, "OMP_NUM_THREADS").result(timeout=120) == "1"
        first.shutdown()
        assert os.environ.get("OPENBLAS_NUM_THREADS") == "1"  # the second pool still spawns workers
        # Two tasks at once: the second pool starts its second worker now.
        waiting = [second.submit(_environment_after, 1.0, names) for _ in range(2)]
        assert [future.result(timeout=120) for future in waiting] == [["1"] * 3] * 2
        os.environ["MKL_NUM_THREADS"] = "4"  # the caller's change while a pool runs
    finally:
        first.shutdown()
        second.shutdown()
    assert os.environ.get("OPENBLAS_NUM_THREADS") == "3"
    assert "OMP_NUM_THREADS" not in os.environ
    assert os.environ.get("MKL_NUM_THREADS") == "4"
    dropped = process_pool(1)
    assert os.environ.get("OPENBLAS_NUM_THREADS") == "1"
    del dropped  # never shut down: its collection restores the caller's values
    gc.collect()
    assert os.environ.get("OPENBLAS_NUM_THREADS") == "3"


def _environment_after(seconds: float, names: tuple[str, ...]) -> list[str | None]:
    import os
    import time

    time.sleep(seconds)
    return [os.environ.get(name) for name in names]


def test_a_setting_builds_one_diagram_and_its_trials_equal_fresh_builds():
    specs = [TrialSpec("noise", "normal-0.2/shifting", index, 5, quick=True) for index in range(3)]
    before = built_diagrams()
    reused = [run_trial(spec) for spec in specs]
    assert built_diagrams() - before <= 1  # 0 when an earlier test built this setting's diagram
    assert built_diagrams() >= 1
    fresh = [run_trial(spec, reuse_diagram=False) for spec in specs]
    for a, b in zip(reused, fresh, strict=True):
        assert json.dumps(deterministic_part(a), sort_keys=True) == json.dumps(
            deterministic_part(b), sort_keys=True
        )
    # The trials differ (goal, noise, guess), so the shared diagram did not leak one into another.
    assert reused[0]["final_goal_estimate"] != reused[1]["final_goal_estimate"]


def test_resume_after_an_interruption_computes_only_the_missing_trials(tmp_path, capsys):
    out = tmp_path / "study"
    with pytest.raises(KeyboardInterrupt):
        run_study(
            "three-switches", 2, out, executor=CountingExecutor(stop_after=2), quick=True, progress=False
        )
    finished = _trial_files(out)
    assert len(finished) == 2 and not (out / "summary.json").exists()
    stamps = {name: path.stat().st_mtime_ns for name, path in finished.items()}
    contents = {name: path.read_text() for name, path in finished.items()}
    deterministic = {name: _deterministic(path) for name, path in finished.items()}

    same = "the 'three-switches' study with --seed 0 \\(a scaled-down test run\\)"
    with pytest.raises(ValueError, match=f"already holds {same}; pass --resume to continue it"):
        run_study("three-switches", 2, out, quick=True, progress=False)
    # Another study in the folder: no advice to resume it, and the identities in words.
    with pytest.raises(ValueError, match=f"already holds {same}; choose another folder"):
        run_study("three-switches", 2, out, base_seed=1, quick=True, progress=False)
    other = "the 'three-switches' study with --seed 1"
    with pytest.raises(ValueError, match=f"--resume: .* holds {same}, not {other}"):
        run_study("three-switches", 2, out, resume=True, base_seed=1, quick=True, progress=False)

    executor = CountingExecutor()
    result = run_study("three-switches", 2, out, executor=executor, resume=True, quick=True, progress=False)
    assert (result.computed, result.resumed) == (2, 2) and len(executor.submitted) == 2
    assert {spec.relative_path for spec in executor.submitted}.isdisjoint(finished)
    for name, path in finished.items():
        assert path.stat().st_mtime_ns == stamps[name] and path.read_text() == contents[name]
    assert len(_trial_files(out)) == 4 and (out / "summary.json").exists()
    # A resume that computes nothing only redraws the summary and adds no wall time.
    wall = json.loads((out / "study.json").read_text())["wall_seconds"]
    assert wall > 0
    result = run_study(
        "three-switches", 2, out, executor=CountingExecutor(), resume=True, quick=True, progress=False
    )
    assert result.computed == 0 and result.wall_seconds == wall
    assert json.loads((out / "study.json").read_text())["wall_seconds"] == wall
    capsys.readouterr()
    # A resume with fewer trials says that it summarises the first ones; the others come back.
    fewer = run_study(
        "three-switches", 1, out, executor=CountingExecutor(), resume=True, quick=True, progress=False
    )
    assert fewer.computed == 0 and {len(records) for records in fewer.records.values()} == {1}
    said = "holds 2 stored trials beyond the first 1 per setting; this run summarises the first 1"
    err = capsys.readouterr().err
    assert said in err and "a resume with --trials 2 uses them again" in err
    (out / "study.json").unlink()  # the files say so, also without the study's record (and again)
    run_study("three-switches", 1, out, executor=CountingExecutor(), resume=True, quick=True, progress=False)
    assert said in capsys.readouterr().err
    again = run_study(
        "three-switches", 2, out, executor=CountingExecutor(), resume=True, quick=True, progress=False
    )
    assert (again.computed, again.resumed) == (0, 4) and capsys.readouterr().err == ""

    # A corrupt trial file is recomputed; nothing else is.
    victim = next(iter(finished.values()))
    victim.write_text("{ not json")
    executor = CountingExecutor()
    run_study("three-switches", 2, out, executor=executor, resume=True, quick=True, progress=False)
    assert [spec.relative_path for spec in executor.submitted] == [str(victim.relative_to(out))]
    assert _deterministic(victim) == deterministic[str(victim.relative_to(out))]


def test_json_files_are_replaced_whole_with_a_plain_files_permissions(tmp_path):
    import os

    from oip_drake.experiments import write_json_atomic

    path = write_json_atomic(tmp_path / "sub" / "a.json", {"x": 1})
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
    with pytest.raises(ValueError):  # NaN is refused: the old file stays, no temporary is left
        write_json_atomic(path, {"x": float("nan")})
    assert json.loads(path.read_text()) == {"x": 1} and [p.name for p in path.parent.iterdir()] == ["a.json"]


def test_a_running_study_keeps_its_wall_time_in_the_study_file(tmp_path, monkeypatch):
    """A run killed outright (kill -9) writes nothing at its end; the wall time written while it
    runs is what a resume adds to."""
    from oip_drake.experiments import runner

    monkeypatch.setattr(runner, "WALL_CHECKPOINT_SECONDS", 0.0)
    out = tmp_path / "study"
    seen = []

    class Watching(CountingExecutor):
        def submit(self, fn, /, *args, **kwargs):
            seen.append(json.loads((out / "study.json").read_text())["wall_seconds"])
            return super().submit(fn, *args, **kwargs)

    run_study("three-switches", 2, out, executor=Watching(), quick=True, progress=False)
    assert len(seen) == 4 and seen[0] == 0.0
    assert 0 < seen[1] < seen[2] < seen[3]  # written after each stored trial, before the end
    assert json.loads((out / "study.json").read_text())["wall_seconds"] >= seen[3]


def test_summary_only_summarises_the_stored_trials_of_a_partial_or_older_study(tmp_path, capsys):
    """A study stopped part way (or still running) is summarised from its first complete trials,
    into partial/; records made by other code are used and counted; records of other settings,
    unreadable ones and another study's are refused."""
    out = tmp_path / "study"
    settings = get_experiment("three-switches").settings(True)
    with pytest.raises(KeyboardInterrupt):  # trial 0 of every setting, and trial 1 of one
        run_study(
            "three-switches", 3, out, executor=CountingExecutor(stop_after=len(settings) + 1),
            quick=True, progress=False,
        )  # fmt: skip
    stored = {name: path.read_text() for name, path in _trial_files(out).items()}
    result = summarize_study("three-switches", out)
    assert result.computed == 0 and {len(records) for records in result.records.values()} == {1}
    assert "summarising the first 1 trial per setting of 3" in capsys.readouterr().err
    assert {name: path.read_text() for name, path in _trial_files(out).items()} == stored  # none run
    assert result.out_dir == out / "partial" and not (out / "summary.json").exists()
    summary = json.loads((out / "partial" / "summary.json").read_text())
    assert summary["trials_per_setting"] == 1 and "another version" not in " ".join(summary["notes"])
    assert (out / "partial" / "summary.md").exists() and summary["figures"]
    tables = summary["tables"]
    # All the trials asked for are there: the study's own summary.
    assert summarize_study("three-switches", out, 1).out_dir == out and (out / "summary.json").exists()

    # A record of other code is used, and the summary says so.
    path = out / TrialSpec("three-switches", settings[0], 0, 0, True).relative_path
    record = json.loads(path.read_text())
    record["estimator_settings"]["code"] = "0" * 16
    path.write_text(json.dumps(record))
    summarize_study("three-switches", out, 1)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tables"] == tables  # the same data, only its code fingerprint changed
    assert f"1 of these {len(settings)} trials were made by another version" in " ".join(summary["notes"])
    with pytest.raises(
        ValueError, match=r"holds the 'three-switches' study with --seed 0 .*, not .*--seed 1"
    ):
        summarize_study("three-switches", out, base_seed=1)
    with pytest.raises(ValueError, match="not the 'two-switches' study"):
        summarize_study("two-switches", out)
    # Other estimator settings, or another scenario (the study changed): refused.
    for field, change in (("estimator_settings", {"max_retries": 99}), ("scenario", {"horizon": 7})):
        changed = {**record, field: {**record[field], **change}}
        path.write_text(json.dumps(changed))
        with pytest.raises(ValueError, match="another scenario or other estimator settings"):
            summarize_study("three-switches", out)
    # An unreadable record, or another study's, before the last complete trial: refused, not cut.
    path.write_text("{ not json")
    with pytest.raises(ValueError, match=r"was unreadable.*--resume runs it again"):
        summarize_study("three-switches", out)
    path.write_text(json.dumps({**record, "base_seed": 5}))
    with pytest.raises(ValueError, match="was of another study"):
        summarize_study("three-switches", out)
    with pytest.raises(ValueError, match="holds no study"):
        summarize_study("three-switches", tmp_path / "empty")


def test_summary_only_without_a_study_file_counts_the_stored_trials(tmp_path, capsys):
    out = tmp_path / "study"
    run_study("three-switches", 2, out, executor=CountingExecutor(), quick=True, progress=False)
    (out / "study.json").unlink()
    (out / "summary.json").unlink()
    result = summarize_study("three-switches", out)
    assert result.out_dir == out and {len(records) for records in result.records.values()} == {2}
    assert capsys.readouterr().err == ""
    assert "wall time is not known" in " ".join(json.loads((out / "summary.json").read_text())["notes"])
    # A record of other code that lacks what the summary reads: an error naming the cause.
    setting = get_experiment("three-switches").settings(True)[0]
    path = out / TrialSpec("three-switches", setting, 1, 0, True).relative_path
    record = json.loads(path.read_text())
    record["estimator_settings"]["code"] = "0" * 16
    del record["goal_error"]
    path.write_text(json.dumps(record))
    with pytest.raises(ValueError, match="lack what this version's summary reads"):
        summarize_study("three-switches", out)


def test_summary_only_on_the_command_line(tmp_path, capsys):
    out = tmp_path / "study"
    run_study("three-switches", 1, out, executor=CountingExecutor(), quick=True, progress=False)
    (out / "summary.md").unlink()
    assert main(["experiment", "three-switches", "--out", str(out), "--quick", "--summary-only"]) == 0
    captured = capsys.readouterr()
    assert "summary of 1 stored trial per setting" in captured.err and (out / "summary.md").exists()
    assert str(out / "summary.md") in captured.out
    # More trials asked for than stored: a partial summary, and the paths printed are its own.
    args = ["experiment", "three-switches", "--out", str(out), "--quick", "--summary-only", "--trials", "2"]
    assert main(args) == 0
    assert str(out / "partial" / "summary.md") in capsys.readouterr().out
    for extra in (["--resume"], ["--workers", "2"]):
        args = ["experiment", "three-switches", "--out", str(out), "--quick", "--summary-only", *extra]
        assert main(args) == 2
        assert "--summary-only runs no trial" in capsys.readouterr().err
    assert main(["experiment", "three-switches", "--out", str(tmp_path / "none"), "--summary-only"]) == 2
    assert "holds no trials/ folder" in capsys.readouterr().err


def test_an_interrupted_study_writes_the_trials_that_finish_while_it_stops(tmp_path, monkeypatch):
    """Interrupted (Ctrl-C or kill) while trials run in the pool's workers: the trials that
    finish while the pool shuts down are written (they were thrown away), those not started
    are not run."""
    import concurrent.futures as cf

    from oip_drake.experiments import runner

    calls = {"wait": 0}
    real_wait = cf.wait

    def interrupted_wait(*args, **kwargs):
        calls["wait"] += 1
        if calls["wait"] == 2:
            raise KeyboardInterrupt
        return real_wait(*args, **kwargs)

    monkeypatch.setattr(runner.cf, "wait", interrupted_wait)
    submitted, started = [], []

    class Pool(cf.ThreadPoolExecutor):
        def submit(self, fn, /, *args, **kwargs):
            submitted.append(args[0])

            def run(*args, **kwargs):
                started.append(args[0])
                return fn(*args, **kwargs)

            return super().submit(run, *args, **kwargs)

    out = tmp_path / "study"
    with Pool(2) as pool, pytest.raises(KeyboardInterrupt):
        run_study("three-switches", 3, out, executor=pool, max_in_flight=2, quick=True, progress=False)
    assert len(submitted) == 3 and len(started) >= 2  # two at first, one after the first finished
    assert sorted(_trial_files(out)) == sorted(spec.relative_path for spec in started)

    # A second interrupt while the running trials finish does not lose them either.
    calls["wait"] = 0
    real_as_completed = cf.as_completed
    interrupted = {"done": False}

    def interrupted_as_completed(*args, **kwargs):
        if not interrupted["done"]:
            interrupted["done"] = True
            raise KeyboardInterrupt
        return real_as_completed(*args, **kwargs)

    monkeypatch.setattr(runner.cf, "as_completed", interrupted_as_completed)
    submitted.clear()
    started.clear()
    out = tmp_path / "again"
    with Pool(2) as pool, pytest.raises(KeyboardInterrupt):
        run_study("three-switches", 3, out, executor=pool, max_in_flight=2, quick=True, progress=False)
    assert interrupted["done"] and len(started) >= 2
    assert sorted(_trial_files(out)) == sorted(spec.relative_path for spec in started)


def test_resume_without_a_study_file_refuses_another_studys_trials(tmp_path):
    out = tmp_path / "study"
    run_study("three-switches", 1, out, executor=CountingExecutor(), quick=True, progress=False)
    (out / "study.json").unlink()
    (out / "trials" / "stray.json").write_text("{}")  # a readable file of no study
    before = {name: path.read_text() for name, path in _trial_files(out).items()}
    stored = "the 'three-switches' study with --seed 0 .*, not the 'two-switches'"
    with pytest.raises(ValueError, match=f"holds {stored}"):
        run_study(
            "two-switches", 1, out, executor=CountingExecutor(), resume=True, quick=True, progress=False
        )
    assert {name: path.read_text() for name, path in _trial_files(out).items()} == before
    # The same study resumes from its records alone.
    result = run_study("three-switches", 1, out, executor=CountingExecutor(), resume=True, quick=True,
                       progress=False)  # fmt: skip
    assert (result.computed, result.resumed) == (0, len(before) - 1)
    (out / "study.json").unlink()
    (out / "trials" / "other.json").write_text(json.dumps({"experiment": "two-switches", "base_seed": 0,
                                                           "quick": True}))  # fmt: skip
    with pytest.raises(ValueError, match="several studies"):
        run_study(
            "three-switches", 1, out, executor=CountingExecutor(), resume=True, quick=True, progress=False
        )
    # Without --resume such a folder gets no advice to resume it (a resume would fail as above).
    with pytest.raises(ValueError, match="already holds trial files; choose another folder"):
        run_study("three-switches", 1, out, executor=CountingExecutor(), quick=True, progress=False)


def test_a_worker_whose_source_changed_refuses_to_run_a_trial():
    from oip_drake.experiments.runner import SourceChangedError, code_fingerprint

    spec = TrialSpec("three-switches", get_experiment("three-switches").settings(True)[0], 0, 0, True)
    with pytest.raises(SourceChangedError, match="source changed"):
        run_trial(spec, code="0" * 16)
    assert run_trial(spec, code=code_fingerprint())["estimator_settings"]["code"] == code_fingerprint()


@pytest.mark.parametrize(
    "field, change",
    [
        ("scenario", lambda record: record["scenario"].update(memory=5)),
        # A record made when adaptive memory's defaults or the solver options were others: its
        # scenario dict is the same, its estimator settings are not.
        ("estimator_settings", lambda record: record["estimator_settings"]["solver_options"].update(
            max_iterations=1)),
        # A record made with the absolute floor alone (before the relative floor, or with it off).
        ("estimator_settings", lambda record: record["estimator_settings"].update(relative_floor=0.0)),
        ("estimator_settings", lambda record: record["estimator_settings"].pop("relative_floor")),
        # A record made with another goal random walk, or before the walk was recorded.
        ("estimator_settings", lambda record: record["estimator_settings"].update(goal_random_walk=1e-3)),
        ("estimator_settings", lambda record: record["estimator_settings"].pop("goal_random_walk")),
        # A record made before the retries from the other state guess and by continuation.
        ("estimator_settings", lambda record: record["estimator_settings"].pop("failed_solve_retries")),
        # A record made with another default of the start-state hypotheses, or by other code.
        ("estimator_settings", lambda record: record["estimator_settings"]["start_state"].update(
            hypothesis_steps=0)),
        ("estimator_settings", lambda record: record["estimator_settings"].update(code="0" * 16)),
    ],
)  # fmt: skip
def test_resume_runs_again_a_trial_made_with_other_settings(tmp_path, capsys, field, change):
    out = tmp_path / "study"
    run_study("three-switches", 2, out, executor=CountingExecutor(), quick=True, progress=False)
    victim = next(iter(_trial_files(out).values()))
    expected = _deterministic(victim)
    record = json.loads(victim.read_text())
    change(record)
    victim.write_text(json.dumps(record))
    executor = CountingExecutor()
    result = run_study("three-switches", 2, out, executor=executor, resume=True, quick=True, progress=False)
    assert [spec.relative_path for spec in executor.submitted] == [str(victim.relative_to(out))]
    assert (result.computed, result.resumed) == (1, 3)
    assert "1 stored trial was made with other settings" in capsys.readouterr().err
    assert _deterministic(victim) == expected


@pytest.mark.parametrize("name", EXPERIMENT_NAMES)
def test_each_experiment_runs_end_to_end_and_writes_figures_and_tables(name, tmp_path, capsys):
    out = tmp_path / name
    assert main(["experiment", name, "--trials", "2", "--out", str(out), "--workers", "1", "--quick"]) == 0
    captured = capsys.readouterr()
    assert f"{name}:" in captured.err and "trials/s" in captured.err and "ETA" in captured.err
    summary = json.loads((out / "summary.json").read_text())
    experiment = get_experiment(name)
    settings = experiment.settings(True)
    assert len(_trial_files(out)) == 2 * len(settings)
    assert summary["trials_per_setting"] == 2 and summary["tables"] and summary["figures"]
    if name == "noise":
        # The paper's mean +-3 std figure, and the medians that a few far-off trials cannot move.
        assert {"noise_err13.png", "noise_err3_median.png"} <= set(summary["figures"])
    for table in summary["tables"]:
        assert table["rows"] and all(len(row) == len(table["headers"]) for row in table["rows"])
    markdown = (out / "summary.md").read_text()
    assert markdown.startswith(f"## {name}") and "|---|" in markdown
    for figure in summary["figures"]:
        path = out / figure
        assert path.suffix == ".png" and 5_000 < path.stat().st_size < 300_000, figure
        assert figure in markdown and str(path) in captured.out
    # Every stored scenario is rebuilt exactly from (experiment, setting, index, base seed, size).
    for path in _trial_files(out).values():
        record = json.loads(path.read_text())
        spec = TrialSpec(name, record["setting"], record["index"], record["base_seed"], record["quick"])
        assert experiment.scenario(spec).to_dict() == record["scenario"]
        assert len(record["goal_error"]) == record["scenario"]["horizon"]
        assert all(v is None or math.isfinite(v) for v in record["goal_error"])
    # So a resume finds every trial made with today's settings and computes none.
    executor = CountingExecutor()
    result = run_study(name, 2, out, executor=executor, resume=True, quick=True, progress=False)
    assert result.computed == 0 and not executor.submitted


def test_switch_interval_goals_are_five_metres_from_the_agent_at_each_switch():
    experiment = get_experiment("switch-interval")
    scenario = experiment.scenario(TrialSpec("switch-interval", "delta-4-shifting", 3, 0, True))
    schedule = [(step, np.array(goal)) for step, goal in scenario.goal_schedule]
    assert [step for step, _ in schedule] == [0, 4, 8, 12]
    model = get_model("quadrotor")
    states, _ = simulate_agent(model, scenario.dt, scenario.horizon, model.default_theta(), schedule)
    for step, goal in schedule:
        assert goal[2] == 1.0
        assert np.hypot(*(goal[:2] - states[step][:2])) == pytest.approx(5.0, abs=1e-6)
    ocil = experiment.scenario(TrialSpec("switch-interval", "delta-4-ocil", 3, 0, True))
    assert ocil.goal_schedule == scenario.goal_schedule and ocil.memory is None


def test_case_seeds_are_deterministic_and_distinct():
    assert case_seeds(0, 1)[:2] == case_seeds(0, 1)[:2]
    assert case_seeds(0, 1)[2].uniform() == case_seeds(0, 1)[2].uniform()
    assert len({case_seeds(0, i)[0] for i in range(50)} | {case_seeds(1, i)[0] for i in range(50)}) == 100


def test_bad_arguments_are_clear_errors(tmp_path, capsys):
    assert main(["experiment", "nosie", "--trials", "2", "--out", str(tmp_path / "x")]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "unknown experiment 'nosie'" in error[0] and "switch-interval" in error[0]
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="trials"):
        run_study("noise", 0, tmp_path / "y")
    with pytest.raises(ValueError, match="workers"):
        run_study("noise", 2, tmp_path / "y", workers=0)
    with pytest.raises(ValueError, match="seed"):
        run_study("noise", 2, tmp_path / "y", base_seed=-1)
    with pytest.raises(ValueError, match="trials: expected at most"):
        run_study("noise", 10**9, tmp_path / "y")  # its task list would fill the memory
    for option, value in (
        ("--trials", "0"),
        ("--trials", "1000000000"),
        ("--workers", "0"),
        ("--seed", "-1"),
    ):
        assert main(["experiment", "noise", option, value, "--out", str(tmp_path / "z")]) == 2
        error = capsys.readouterr().err.strip().splitlines()
        assert len(error) == 1 and f"error: {option}: expected" in error[0], error
    assert not (tmp_path / "y").exists() and not (tmp_path / "z").exists()


def test_switch_tracking_pairs_share_their_case_and_differ_only_in_the_start_state():
    experiment = get_experiment("switch-tracking")
    for case in ("two-switches", "delta-20"):
        for noise in ("normal-0", "normal-0.05"):
            spec = {
                s: TrialSpec("switch-tracking", f"{case}/{noise}/{s}", 2, 0, True)
                for s in ("estimated", "observed")
            }
            estimated, observed = (experiment.scenario(spec[s]).to_dict() for s in ("estimated", "observed"))
            assert estimated.pop("start_state", "estimated") == "estimated"
            assert observed.pop("start_state") == "observed"
            estimated.pop("name"), observed.pop("name")
            assert estimated == observed
            assert (estimated["noise"]["sigma"] > 0) == (noise != "normal-0")
    other = experiment.scenario(
        TrialSpec("switch-tracking", "two-switches/normal-0.05/estimated", 3, 0, True)
    )
    assert other.noise.seed != experiment.scenario(spec["estimated"]).noise.seed
    # The drift boost's and the constant goal's variants differ from the estimated start state in
    # one filter entry each.
    for noise in ("normal-0", "normal-0.05"):
        plain = experiment.scenario(TrialSpec("switch-tracking", f"delta-20/{noise}/estimated", 2, 0, True))
        assert plain.filter.Q_goal_position is None  # the default walk
        for variant, entry, value in (
            ("estimated-boost", "start_process_boost", StartProcessBoost().to_dict()),
            ("estimated-no-walk", "Q_goal_position", 0.0),
        ):
            setting = f"delta-20/{noise}/{variant}"
            document = experiment.scenario(TrialSpec("switch-tracking", setting, 2, 0, True)).to_dict()
            assert document["filter"].pop(entry) == value
            assert {**document, "name": ""} == {**plain.to_dict(), "name": ""}


def test_noise_study_methods_share_their_trial_and_the_shifting_one_drifts_its_start_slowly():
    experiment = get_experiment("noise")
    for level in ("normal-0", "normal-0.5", "uniform-1.0"):
        ocil, shifting = (
            experiment.scenario(TrialSpec("noise", f"{level}/{method}", 4, 0, False)).to_dict()
            for method in ("ocil", "shifting")
        )
        assert ocil.pop("memory") is None and shifting.pop("memory") == 10
        assert "Q_start" not in ocil["filter"]
        assert shifting["filter"].pop("Q_start") == pytest.approx(0.1 * shifting["filter"]["R"], rel=1e-12)
        ocil.pop("name"), shifting.pop("name")
        assert ocil == shifting


def test_the_code_fingerprint_follows_the_modules_that_make_the_records(tmp_path, monkeypatch):
    import shutil

    from oip_drake.experiments import runner

    package = Path(runner.__file__).resolve().parents[1]
    copy = tmp_path / "oip_drake"
    shutil.copytree(package, copy, ignore=shutil.ignore_patterns("__pycache__"))

    def fingerprint():
        runner.code_fingerprint.cache_clear()
        monkeypatch.setattr(runner, "__file__", str(copy / "experiments" / "runner.py"))
        return runner.code_fingerprint()

    original = fingerprint()
    (copy / "plotting.py").write_text((copy / "plotting.py").read_text() + "\n# a presentation change\n")
    assert fingerprint() == original
    estimator = copy / "estimator.py"
    estimator.write_bytes(estimator.read_bytes().replace(b"\n", b"\r\n"))
    assert fingerprint() == original  # line endings do not count
    estimator.write_text(estimator.read_text() + "\n# a change\n")
    assert fingerprint() != original
    runner.code_fingerprint.cache_clear()


def test_adaptive_detections_count_from_the_step_after_a_switch_and_report_their_chance_level():
    from oip_drake.experiments.adaptive import DETECTION_WINDOW, START_STEPS, trial_statistics

    T = 60

    def record(detections):
        status = ["initial"] + ["updated"] * (T - 1)
        return {
            "goal_error": [1.0] * T, "switch_steps": [20, 40], "detections": detections, "status": status,
            "timing": {"update_seconds": [5.0] + [0.01] * (T - 1)},
        }  # fmt: skip

    # At k = 20 no observation has seen the switch: a false alarm. 43 is switch 40's, 57 too late.
    # 3 and 15 are start detections (the first estimate settling), 16 is a false alarm.
    assert START_STEPS == 15
    stats = trial_statistics([record([3, 20, 23]), record([15, 16, 43, 57]), record([])], length=5)
    assert stats["detected_fraction"] == 2 / 6
    assert stats["detection_delay_mean"] == (3 + 3) / 2
    assert stats["start_detection_fraction"] == 2 / 3
    alarm_rate = 3 / (3 * (T - 1 - START_STEPS))  # the updates after the start steps
    assert stats["false_alarms_per_100_steps"] == pytest.approx(100 * alarm_rate)
    assert stats["chance_detected_fraction"] == pytest.approx(1 - (1 - alarm_rate) ** DETECTION_WINDOW)
    assert stats["update_ms_median"] == pytest.approx(10.0)  # step 0 makes no update

    # A first switch within the start steps (the quick runs) ends them the step before it; a
    # detection at the switch itself is a false alarm, one after it that switch's detection.
    early = record([3, 5, 6]) | {"switch_steps": [5]}
    stats = trial_statistics([early], length=5)
    assert stats["start_detection_fraction"] == 1.0 and stats["detected_fraction"] == 1.0
    assert stats["detection_delay_mean"] == 1
    assert stats["false_alarms_per_100_steps"] == pytest.approx(100 * 1 / (T - 5))  # updates at k >= 5
    # No switch (the fixed goal): detections in the start steps are start detections, later ones
    # false alarms, and there is no detection figure.
    fixed = record([2, 30]) | {"switch_steps": []}
    stats = trial_statistics([fixed, record([]) | {"switch_steps": []}], length=5)
    assert stats["start_detection_fraction"] == 0.5
    assert stats["false_alarms_per_100_steps"] == pytest.approx(100 * 1 / (2 * (T - 1 - START_STEPS)))
    assert np.isnan(stats["detected_fraction"]) and np.isnan(stats["chance_detected_fraction"])
    # No update after the start steps: no rate (not a rate of 0).
    short = {**record([3]), "status": ["initial"] + ["updated"] * START_STEPS}
    stats = trial_statistics([short], length=5)
    assert np.isnan(stats["false_alarms_per_100_steps"]) and np.isnan(stats["chance_detected_fraction"])


def test_each_adaptive_method_gets_its_comparison_row_and_its_detection_columns():
    """Both adaptive methods (uncapped and capped) are compared with the best fixed window of each
    phase and show their detections; the capped one's scenario caps the window (scaled down in
    the quick runs, whose horizons are shorter)."""
    from oip_drake.adaptive_memory import AdaptiveMemory
    from oip_drake.experiments.adaptive import AdaptiveExperiment, _comparison_rows, _row

    def stats(after, final):
        return {
            "before_first_switch": 2.0, "after_switch": after, "final_err13_mean": final,
            "final_err13_median": final, "detection_delay_mean": 1.5, "detected_fraction": 1.0,
            "chance_detected_fraction": 0.1, "false_alarms_per_100_steps": 0.5, "skipped_fraction": 0.0,
            "start_detection_fraction": 0.25, "update_ms_median": 7.0,
        }  # fmt: skip

    statistics = {
        "adaptive": stats([1.0, 2.0], 4.0), "adaptive-20": stats([2.0, 1.0], 1.0),
        "tm5": stats([4.0, 8.0], 8.0), "tm10": stats([8.0, 4.0], 2.0), "ocil": stats([0.1, 0.1], 0.1),
    }  # fmt: skip
    rows = _comparison_rows("R2", "noise-0", statistics)
    assert [row[2] for row in rows] == ["adaptive", "adaptive, max_memory 20"]
    assert [row[4] for row in rows] == ["0.25 / 0.5", "0.5 / 0.25"]  # against T_m = 5, then T_m = 10
    assert [row[5] for row in rows] == ["2", "0.5"]  # OCIL is not a fixed window
    for method in ("adaptive", "adaptive-20"):
        assert _row("R2", method, 3, statistics[method])[7:10] == ["1.5 (100 %; chance 10 %)", "0.5", "25 %"]
    assert _row("R2", "tm5", 3, statistics["tm5"])[7:10] == ["n/a", "n/a", "n/a"]
    for quick, cap in ((False, 20), (True, 5)):
        spec = TrialSpec("adaptive", "r2/noise-0/adaptive-20", 0, 0, quick)
        assert AdaptiveExperiment().scenario(spec).memory == AdaptiveMemory(max_memory=cap)


def test_skipped_updates_leave_out_step_0_and_steps_past_the_horizon():
    from oip_drake.estimator import STATUS_HORIZON_ENDED
    from oip_drake.experiments.summaries import skipped_updates

    record = {"status": ["initial", "updated", "skipped-solver-failure", "updated", STATUS_HORIZON_ENDED]}
    assert skipped_updates([record, record]) == (2, 6)


def test_a_trial_whose_agent_cannot_plan_is_named_in_the_error(monkeypatch):
    import oip_drake.diagrams
    from oip_drake.agent import AgentPlanError

    def failing_agent(*args, **kwargs):
        raise AgentPlanError("the agent's plan at step 0 did not converge")

    monkeypatch.setattr(oip_drake.diagrams, "simulate", failing_agent)
    setting = get_experiment("three-switches").settings(True)[0]
    spec = TrialSpec("three-switches", setting, 7, 3, True)
    with pytest.raises(AgentPlanError) as error:
        run_trial(spec, reuse_diagram=False)
    assert str(error.value) == (
        f"three-switches trial {setting}/7 (base seed 3, quick): the agent's plan at step 0 did not converge"
    )
