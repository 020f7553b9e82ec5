"""The command line: simulate, error messages, diagrams; everything headless."""

import argparse
import json
import os
import sys
from importlib import metadata
from pathlib import Path

import matplotlib
import pytest

from oip_drake.cli import main
from oip_drake.diagram_files import canonical_diagrams, diagram_structure
from oip_drake.outputs import writable_file

ROOT = Path(__file__).resolve().parents[1]


def test_simulate_r2_writes_results_and_figures(tmp_path, capsys):
    backend = matplotlib.get_backend()
    assert main(["simulate", "r2", "--out", str(tmp_path), "--residual-convention", "reference-code"]) == 0
    data = json.loads((tmp_path / "results.json").read_text())
    assert len(data["goal_error"]) == 100 and data["scenario"]["residual_convention"] == "reference-code"
    assert abs(data["goal_error"][99] - 0.101) / 0.101 < 0.01
    for name in ("goal_error.png", "top_view.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    assert matplotlib.get_backend() == backend  # the command drew without touching it
    assert "convention = reference-code, start state = observed" in capsys.readouterr().err


def test_bad_scenario_field_exits_nonzero_with_one_line(tmp_path, capsys):
    scenario = json.loads(json.dumps({"name": "bad", "horizon": 20, "memory": 5, "dt": -0.1,
                                      "goal_schedule": [{"step": 0, "goal": [1, 2, 1]}]}))  # fmt: skip
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(scenario))
    assert main(["simulate", str(path), "--out", str(tmp_path / "out"), "--no-plots"]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "dt" in error[0] and "Traceback" not in error[0]
    assert not (tmp_path / "out").exists()


def test_bad_memory_flag_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["simulate", "r2", "--memory", "0"])
    assert exit_info.value.code == 2 and "--memory" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["simulation", "replay"])
def test_committed_diagrams_match_the_builders(name):
    committed = json.loads((ROOT / "diagrams" / f"{name}.structure.json").read_text())
    assert diagram_structure(canonical_diagrams()[name]) == committed
    assert (ROOT / "diagrams" / f"{name}.dot").read_text().startswith("digraph")


NEW_USER_MISTAKES = [
    ("horizon", 10**9),
    ("goal", 1e300),
    ("dt", 1e-300),
    ("dt", 100),
    ("P0", 1e300),
]


@pytest.mark.parametrize("field, value", NEW_USER_MISTAKES, ids=[f"{f}={v!r}" for f, v in NEW_USER_MISTAKES])
def test_absurd_scenario_values_fail_before_the_run(field, value, tmp_path, capsys):
    scenario = {
        "name": "absurd",
        "horizon": 20,
        "memory": 5,
        "goal_schedule": [{"step": 0, "goal": [1, 2, 1]}],
    }
    if field == "goal":
        scenario["goal_schedule"][0]["goal"] = [value, 2, 1]
    elif field == "P0":
        scenario["filter"] = {"P0": value}
    else:
        scenario[field] = value
    path = tmp_path / "absurd.json"
    path.write_text(json.dumps(scenario))
    assert main(["simulate", str(path), "--out", str(tmp_path / "out"), "--no-plots"]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "Traceback" not in error[0], error
    assert error[0].startswith("oip-drake simulate: error: "), error
    assert ("goal_schedule[0].goal[0]" if field == "goal" else field) in error[0], error
    assert not (tmp_path / "out").exists()


def _subcommands():
    from oip_drake.cli import _parser

    parser = _parser()
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return action.choices


def test_version_comes_from_the_package_metadata(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"oip-drake {metadata.version('oip-drake')}"


@pytest.mark.parametrize("name", sorted(_subcommands()))
def test_every_subcommand_has_a_description_and_every_option_its_default(name):
    command = _subcommands()[name]
    assert command.description and len(command.description) > 40
    for action in command._actions:
        if isinstance(action, argparse._HelpAction) or not action.option_strings:
            continue
        assert action.help, (name, action.option_strings)
        if action.help is not argparse.SUPPRESS and not action.required:
            assert "default" in action.help, (name, action.option_strings, action.help)


def test_diagram_without_graphviz_says_so_and_writes_the_same_dot(tmp_path, monkeypatch, capsys):
    import shutil

    monkeypatch.setattr(shutil, "which", lambda program: None)
    assert main(["diagram", "--out", str(tmp_path)]) == 0
    assert "'dot' program was not found" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.svg"))
    for name in ("simulation", "replay"):
        assert (tmp_path / f"{name}.dot").read_text() == (ROOT / "diagrams" / f"{name}.dot").read_text()


def test_the_demo_writes_the_noisy_and_the_exact_run(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    for folder in (tmp_path / "noisy", tmp_path):
        results = json.loads((folder / "results.json").read_text())
        assert {"goal_error.png", "top_view.png"} <= {p.name for p in folder.iterdir()}
        assert all(status in ("initial", "updated") for status in results["status"])
    noisy = json.loads((tmp_path / "noisy" / "results.json").read_text())
    assert noisy["scenario"]["noise"]["sigma"] == 0.05
    # Measured: final err13 0.0036 (noisy) and 4.3e-6 (exact).
    assert noisy["goal_error"][-1] < 0.05
    assert "with noisy observations in" in capsys.readouterr().err


def test_simulate_start_state_option_overrides_the_scenario(tmp_path, capsys):
    """Also: without plots, figures an earlier run left are removed (they showed other results),
    other files are kept; stderr says how many updates were skipped."""
    (tmp_path / "goal_error.png").write_bytes(b"an earlier run's figure")
    (tmp_path / "notes.txt").write_text("the user's")
    assert (
        main(["simulate", "r2-noisy", "--start-state", "observed", "--no-plots", "--out", str(tmp_path)]) == 0
    )
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["scenario"]["start_state"] == "observed"
    assert not (tmp_path / "goal_error.png").exists() and (tmp_path / "notes.txt").exists()
    skipped = sum(status.startswith("skipped") for status in results["status"])
    error = capsys.readouterr().err
    assert f"; {skipped} of 99 updates skipped" in error
    assert "convention = paper, start state = observed" in error


def test_an_estimated_start_state_under_the_reference_code_convention_is_refused(tmp_path, capsys):
    """That convention always starts at the observed state: asking for the estimated one is an
    error, before anything runs, instead of a run that silently does something else."""
    argv = ["simulate", "r2", "--start-state", "estimated", "--residual-convention", "reference-code"]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("oip-drake simulate: error: --start-state estimated: the reference-code")
    assert not (tmp_path / "out").exists()


def test_a_seed_for_a_scenario_without_noise_is_noted(tmp_path, capsys):
    path = tmp_path / "short.json"
    path.write_text(json.dumps({"name": "short", "horizon": 6, "memory": 3,
                                "goal_schedule": [{"step": 0, "goal": [2, 10, 1]}]}))  # fmt: skip
    assert main(["simulate", str(path), "--seed", "5", "--no-plots", "--out", str(tmp_path / "out")]) == 0
    note = "note: --seed 5 changes nothing: scenario 'short' has no observation noise"
    assert note in capsys.readouterr().err


def _stat_fields(pid: int) -> list[str] | None:
    """The fields of ``/proc/PID/stat`` after the command name (state, parent, ...); None when
    the process is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _children(pid: int) -> list[int]:
    """The PIDs of the live processes whose parent is ``pid`` (from /proc)."""
    children = [int(path.name) for path in Path("/proc").glob("[0-9]*")]
    return [child for child in children if (fields := _stat_fields(child)) and int(fields[1]) == pid]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
def test_a_terminated_study_stops_its_workers_and_keeps_its_finished_trials(tmp_path):
    """``kill`` (SIGTERM) on ``oip-drake experiment`` used to end the main process alone: its
    spawned workers lived on, blocked on the dead pipe. Now it is handled as Ctrl-C."""
    import signal
    import subprocess
    import time

    out = tmp_path / "study"
    command = [sys.executable, "-m", "oip_drake.cli", "experiment", "three-switches", "--quick"]
    process = subprocess.Popen(
        [*command, "--trials", "50", "--workers", "2", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 180
    while not list(out.glob("trials/*/*.json")):
        assert process.poll() is None and time.monotonic() < deadline, "no trial finished"
        time.sleep(0.2)
    workers = _children(process.pid)
    assert workers
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130 and "interrupted" in stderr
    written = len(list(out.glob("trials/*/*.json")))
    assert f"interrupted; {written} finished trial{'s' * (written != 1)} in {out / 'trials'};" in stderr
    deadline = time.monotonic() + 30
    while any(Path(f"/proc/{pid}").exists() for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [pid for pid in workers if Path(f"/proc/{pid}").exists()]
    assert (out / "study.json").exists() and not (out / "summary.json").exists()


def _process_start(pid: int) -> int | None:
    """The start time (clock ticks after boot) of live process ``pid``; None when it is gone
    or a zombie (an orphan's reaper may be slow). Comparing start times guards against a PID
    reused by a new process."""
    fields = _stat_fields(pid)
    return None if fields is None or fields[0] in ("Z", "X") else int(fields[19])


def _is_worker(pid: int) -> bool:
    """Whether ``pid`` is a spawned pool worker (not multiprocessing's resource tracker)."""
    try:
        return b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
def test_a_killed_study_leaves_no_workers_running(tmp_path):
    """SIGKILL cannot be handled by the study; its workers notice that their parent is gone and
    end themselves (before, they stayed blocked on the dead parent's queue, re-parented, for
    good)."""
    import signal
    import subprocess
    import time

    out = tmp_path / "study"
    command = [sys.executable, "-m", "oip_drake.cli", "experiment", "three-switches", "--quick"]
    process = subprocess.Popen(
        [*command, "--trials", "50", "--workers", "2", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    workers: dict[int, int | None] = {}
    try:
        deadline = time.monotonic() + 180
        while not list(out.glob("trials/*/*.json")):
            assert process.poll() is None and time.monotonic() < deadline, "no trial finished"
            time.sleep(0.2)
        workers = {pid: _process_start(pid) for pid in _children(process.pid) if _is_worker(pid)}
        assert workers and None not in workers.values()
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)

        def running() -> list[int]:
            return [pid for pid, start in workers.items() if _process_start(pid) == start]

        deadline = time.monotonic() + 20
        while running() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not running()
    finally:
        if process.poll() is None:
            process.kill()
        for pid, start in workers.items():
            if _process_start(pid) == start:
                os.kill(pid, signal.SIGKILL)


def test_bench_json_reports_the_update_figures_and_how_busy_the_machine_was(tmp_path):
    """The bench's entry point (which pins BLAS to one thread) writes every update figure and
    the share of wall time it had a CPU, and prints that share."""
    import subprocess

    from oip_drake import bench

    path = tmp_path / "bench.json"
    command = [sys.executable, "-m", "oip_drake.bench", "--no-snopt", "--no-cold", "--json", str(path)]
    out = subprocess.run(command, capture_output=True, text=True, check=True, timeout=600).stdout
    figures = json.loads(path.read_text())
    assert set(figures["updates"]) == {"R2 paper", "R2 reference-code", "R4 paper"}
    for row in figures["updates"].values():
        assert 0 < row["median_ms"] <= row["p95_ms"] <= row["p99_ms"] <= row["max_ms"]
    assert figures["cold_solves"] == []
    # One thread: its CPU time cannot exceed the wall time by more than the clocks' resolution.
    assert 0 < figures["cpu_share"] <= 1.01
    load = figures["load_average"]
    assert load is None or (len(load) == 3 and all(value >= 0 for value in load))
    assert bench.cpu_share_report(figures["cpu_share"], load) in out
    assert out.splitlines()[-1] == str(path)  # the path written ends stdout, as for every command


def test_bench_checks_its_json_destination_before_it_runs(tmp_path, monkeypatch, capsys):
    """A --json path that cannot be written fails at once (exit status 2), not after the
    minutes the bench takes; a missing folder is no error (the check creates none)."""
    from oip_drake import bench, cli

    def never(*args, **kwargs):
        raise AssertionError("the bench ran before its --json destination was checked")

    monkeypatch.setattr(bench, "run_estimator", never)
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    destinations = [tmp_path, a_file / "bench.json"]
    if Path("/proc/self").is_dir():  # a folder no one can create files in, not even root
        destinations.append(Path("/proc/bench.json"))
    for destination in destinations:
        assert cli.main(["bench", "--no-snopt", "--no-cold", "--json", str(destination)]) == 2
        assert "oip-drake bench: error: --json:" in capsys.readouterr().err
    target, link = tmp_path / "target.json", tmp_path / "link.json"
    link.symlink_to(target)  # dangling: the check leaves the link as it was
    assert writable_file(str(link), "--json") == link and link.is_symlink() and not target.exists()
    nested = tmp_path / "new" / "folder" / "bench.json"
    assert writable_file(str(nested), "--json") == nested
    climbing = tmp_path / "up" / ".." / "down" / "bench.json"
    assert writable_file(str(climbing), "--json") == climbing
    assert not (tmp_path / "up").exists() and not (tmp_path / "down").exists()
    assert not nested.exists() and not (tmp_path / "new").exists()  # the check leaves nothing


def test_bench_says_when_other_processes_took_its_cpu():
    from oip_drake.bench import BUSY_CPU_SHARE, cpu_share_report

    idle = cpu_share_report(0.99, [1.0, 1.1, 0.9])
    assert idle == (
        "the estimator runs had a CPU for 99.0 % of their wall time "
        "(load average over 1 / 5 / 15 min: 1.00 / 1.10 / 0.90)"
    )
    busy = cpu_share_report(BUSY_CPU_SHARE - 0.001, None)
    assert busy.startswith("the estimator runs had a CPU for 94.9 % of their wall time\n")
    assert "other processes took the CPU for part of the time" in busy
    assert "\n" not in cpu_share_report(BUSY_CPU_SHARE, None)


def test_a_scenario_whose_agent_has_no_plan_fails_with_the_agents_error(tmp_path, capsys):
    """The Drake agent raises at its first plan when the OCP does not converge (here a repulsion
    weight that makes quadrotor-hardware's cost unbounded below within 3 s), instead of flying
    an unsolved plan while every estimator update is skipped."""
    from oip_drake.models import get_model

    model = get_model("quadrotor-hardware")
    theta = model.default_theta()
    theta[list(model.parameter_layout.labels).index("w_d")] = 5.0
    scenario = {
        "model": "quadrotor-hardware", "dt": 0.1, "horizon": 30, "memory": 10, "true_theta": theta.tolist(),
        "goal_schedule": [{"step": 0, "goal": [2.5, 1.5, 0.6]}],
    }  # fmt: skip
    path = tmp_path / "unbounded.json"
    path.write_text(json.dumps(scenario))
    assert main(["simulate", str(path), "--out", str(tmp_path / "out"), "--no-plots"]) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith("oip-drake simulate: error: the agent's plan at step 0 (30 steps of 0.1 s")
    assert "unbounded below over this horizon" in error and not (tmp_path / "out" / "results.json").exists()


def test_a_negative_value_without_equals_sign_gets_a_hint(capsys):
    with pytest.raises(SystemExit) as exited:
        main(["replay", "walk.csv", "--model", "ground-robot", "--true-goal", "-1,4"])
    assert exited.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.endswith(
        "argument --true-goal: expected one argument (for a value that starts with '-', write "
        "--true-goal=VALUE)"
    ), error
