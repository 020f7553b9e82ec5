"""The examples run as documented: each prints its result on the last line."""

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, *arguments: str, cwd: Path) -> list[str]:
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    completed = subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), *arguments],
        cwd=cwd, env=environment, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert completed.returncode == 0, completed.stderr
    return completed.stdout.strip().splitlines()


def test_own_diagram_prints_the_final_goal_error_last(tmp_path):
    lines = _run("own_diagram.py", cwd=tmp_path)
    assert lines[-1].startswith("final goal error ")
    assert float(lines[-1].split()[-1]) < 0.05  # err13 over the 13 goal entries (0.0085 measured)
    assert lines[-2] == "59 of 59 updates made, 0 skipped"
    # The README quotes the example's output: it must be what the example prints.
    readme = (ROOT / "README.md").read_text()
    assert "\n".join(lines[-2:]) in readme


def test_the_readme_example_runs_and_prints_the_final_goal_error(tmp_path):
    readme = (ROOT / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", readme, re.DOTALL).group(1)
    (tmp_path / "readme_example.py").write_text(code)
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    completed = subprocess.run(
        [sys.executable, "readme_example.py"], cwd=tmp_path, env=environment, capture_output=True,
        text=True, timeout=300, check=False,
    )  # fmt: skip
    assert completed.returncode == 0, completed.stderr
    last = completed.stdout.strip().splitlines()[-1]
    assert last.startswith("final goal error ") and float(last.split()[-1]) < 0.05
    assert f"# {last.split()[-1]}" in code  # the value the snippet's comment quotes


def test_replay_csv_writes_a_recording_and_finds_its_goal(tmp_path):
    lines = _run("replay_csv.py", cwd=tmp_path)
    assert lines[-1].startswith("final distance to the true goal ")
    assert float(lines[-1].split()[-2]) < 0.1  # m (0.0046 measured; 0.036 with the observed start state)
    assert (tmp_path / "out" / "replay-example" / "flight.csv").exists()
    assert (tmp_path / "out" / "replay-example" / "results.json").exists()


@pytest.mark.skipif(importlib.util.find_spec("dask") is not None, reason="dask is installed")
def test_dask_example_without_dask_says_how_to_install_it(tmp_path):
    lines = _run("monte_carlo_dask.py", cwd=tmp_path)
    assert lines == ['monte_carlo_dask: dask is not installed; install it with: pip install -e ".[dask]"']


def test_own_multibody_plant_prints_what_the_docs_quote(tmp_path):
    lines = _run("own_multibody_plant.py", cwd=tmp_path)
    assert lines[-1].startswith("goal error: ") and float(lines[-1].split()[-2]) < 0.05  # rad
    docs = (ROOT / "docs" / "drake-systems.md").read_text()
    assert "\n".join(f"    {line}" for line in lines[-3:]) in docs
    assert f"goal error {lines[-1].split()[-2]} rad" in (ROOT / "README.md").read_text()


def test_ab_timing_pairs_every_update_and_tells_identical_from_different_results(tmp_path):
    """Against the same package the results are identical; against a copy whose goal walk
    differs they are not. Every update after the first of each run makes one pair."""
    import json
    import shutil

    lines = _run("ab_timing.py", "--baseline", str(ROOT), "--horizon", "12", "--json", "same.json",
                 "--runs", "2", cwd=tmp_path)  # fmt: skip
    assert lines[-1] == "identical results: yes"
    figures = json.loads((tmp_path / "same.json").read_text())
    assert figures["ratio"]["pairs"] == 2 * 11
    assert 0 < figures["ratio"]["q25"] <= figures["ratio"]["median"] <= figures["ratio"]["q75"]
    assert f"{figures['ratio']['pairs']} pairs" in lines[-2]
    changed = tmp_path / "changed"
    shutil.copytree(ROOT / "oip_drake", changed / "oip_drake", ignore=shutil.ignore_patterns("__pycache__"))
    estimator = changed / "oip_drake" / "estimator.py"
    source = estimator.read_text()
    assert "DEFAULT_GOAL_RANDOM_WALK = 1e-4\n" in source
    estimator.write_text(
        source.replace("DEFAULT_GOAL_RANDOM_WALK = 1e-4\n", "DEFAULT_GOAL_RANDOM_WALK = 2e-4\n")
    )
    lines = _run("ab_timing.py", "--baseline", str(ROOT), "--candidate", str(changed), "--horizon", "12",
                 "--runs", "1", cwd=tmp_path)  # fmt: skip
    assert lines[-1] == "identical results: no"


def _ab_timing(*arguments: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "examples" / "ab_timing.py"), *arguments],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip


def test_ab_timing_refuses_a_folder_without_the_package_and_an_unknown_revision(tmp_path):
    completed = _ab_timing("--baseline", str(tmp_path))
    assert completed.returncode == 2
    assert "holds no oip_drake package" in completed.stderr
    if (ROOT / ".git").exists():
        for revision in ("no-such-revision", "--output=x"):
            completed = _ab_timing(f"--baseline-rev={revision}")
            assert completed.returncode == 2 and "--baseline-rev:" in completed.stderr, completed.stderr


@pytest.mark.skipif(not (ROOT / ".git").exists(), reason="not a git clone")
def test_ab_timing_exports_a_revision_and_stops_both_workers_when_one_fails(tmp_path):
    """HEAD's package against the working tree (identical results when the tree's package is
    HEAD's); a candidate package that cannot be imported fails the run, naming the worker."""
    clean = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", "oip_drake"],
                           capture_output=True, text=True, check=True).stdout == ""  # fmt: skip
    completed = _ab_timing("--baseline-rev", "HEAD", "--horizon", "3", "--runs", "1")
    assert completed.returncode == 0, completed.stderr
    if clean:
        assert completed.stdout.strip().splitlines()[-1] == "identical results: yes"
    broken = tmp_path / "broken" / "oip_drake"
    broken.mkdir(parents=True)
    (broken / "__init__.py").write_text("raise ImportError('a broken package')\n")
    completed = _ab_timing("--baseline-rev", "HEAD", "--candidate", str(broken.parent), "--horizon", "3")
    assert completed.returncode == 1
    assert "error: candidate worker:" in completed.stderr and "a broken package" in completed.stderr
