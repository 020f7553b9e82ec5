"""Compare the per-update time of two versions of oip_drake, update by update.

On a shared machine the speed changes from one second to the next (we have seen 2x within a
minute), so two benchmark runs made one after the other compare the machine more than the code.
This script runs both versions at once, in two single-threaded worker processes that take turns:
at each step of the estimator run one version makes its update, then the other (the order
alternates), so the two timings of a pair see nearly the same machine. Both workers run on the
same CPU (where the OS lets a process choose): two CPUs of a shared machine can differ in speed.
It reports each version's median and p95 per update, the median and quartiles of the paired
ratios (candidate / baseline), and whether both versions produced bit-identical estimates (with
a note when their agents simulated different observed states). Each worker checks that it
imported the package it was given.

    python examples/ab_timing.py --baseline-rev HEAD~1            # a git revision of this repo
    python examples/ab_timing.py --baseline /path/with/oip_drake  # a folder holding a package

The candidate is the oip_drake of the repository this script is in (its working tree), or
another revision or folder (``--candidate-rev``, ``--candidate``).
The run is R2 of ``oip-drake bench`` (the quadrotor fed the agent's exact states, memory 10,
paper convention); ``--horizon`` shortens it, ``--runs`` repeats it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

WORKER_FLAG = "--worker"


def worker(horizon: int) -> None:
    """One version's side: builds the run and answers "ready <package folder> <digest of the
    observed states>", then makes one update per line read from stdin ("update"), answering with
    its time in seconds; "digest" answers with a hash of every estimate, covariance and
    prediction so far. Answers go to the original stdout; whatever the package prints goes to
    stderr, so that it cannot be taken for an answer."""
    answers = os.fdopen(os.dup(sys.stdout.fileno()), "w")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    sys.stdout = sys.stderr

    import time

    import numpy as np

    import oip_drake
    from oip_drake.agent import simulate_agent
    from oip_drake.bench import R2_SCHEDULE
    from oip_drake.estimator import FilterSettings, ShiftingHorizonEstimator
    from oip_drake.models import get_model

    if hasattr(os, "sched_setaffinity"):  # both workers on one CPU: two CPUs may differ in speed
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    model = get_model("quadrotor")
    schedule = [(step, goal) for step, goal in R2_SCHEDULE if step < horizon]
    states, _ = simulate_agent(model, 0.15, horizon, model.default_theta(), schedule)
    theta0 = model.theta_with_goal(model.default_theta(), model.default_goal_guess())
    estimator = None
    step = 0
    digest = hashlib.sha256()
    inputs = hashlib.sha256(np.ascontiguousarray(states, dtype=float).tobytes()).hexdigest()
    package = Path(oip_drake.__file__).resolve().parent.parent
    print(f"ready {package} {inputs}", file=answers, flush=True)
    for line in sys.stdin:
        command = line.strip()
        if command == "start":
            estimator = ShiftingHorizonEstimator(
                model, dt=0.15, horizon=horizon, memory=10, initial_theta=theta0,
                filter_settings=FilterSettings.from_scalars(model), residual_convention="paper",
            )  # fmt: skip
            step = 0
            answer = "started"
        elif command == "update":
            start = time.perf_counter()
            report = estimator.update(states[step])
            answer = repr(time.perf_counter() - start)
            step += 1
            for array in (report.theta, report.covariance, report.predicted_states):
                if array is not None:
                    digest.update(np.ascontiguousarray(array, dtype=float).tobytes())
        elif command == "digest":
            answer = digest.hexdigest()
        else:
            answer = f"error: unknown command {command!r}"
        print(answer, file=answers, flush=True)


REPOSITORY = Path(__file__).resolve().parent.parent


class Version:
    """A worker process running the oip_drake package found in the folder ``path``; checks that
    the worker imported that package, and keeps the digest of its input states."""

    def __init__(self, label: str, path: Path, horizon: int):
        self.label = label
        environment = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        environment["PYTHONPATH"] = os.pathsep.join(
            [str(path), *filter(None, [os.environ.get("PYTHONPATH")])]
        )
        command = [sys.executable, __file__, WORKER_FLAG, str(horizon)]
        self.process = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=environment
        )
        words = self._answer().split()
        if len(words) != 3 or words[0] != "ready":
            self._fail(f"expected 'ready', got {' '.join(words)!r}")
        if Path(words[1]) != path.resolve():
            self._fail(f"imported the oip_drake package in {words[1]}, not the one in {path}")
        self.inputs = words[2]

    def _answer(self) -> str:
        return self.process.stdout.readline().strip()

    def _fail(self, message: str):
        self.process.kill()
        raise RuntimeError(f"{self.label} worker: {message}")

    def ask(self, command: str, expected: str | None = None) -> str:
        """Sends ``command``; returns the answer (which must be ``expected`` when given)."""
        self.process.stdin.write(command + "\n")
        self.process.stdin.flush()
        answer = self._answer()
        if not answer or answer.startswith("error") or (expected is not None and answer != expected):
            self._fail(f"expected {expected or 'an answer'} to {command!r}, got {answer!r}")
        return answer

    def close(self) -> None:
        """Ends the worker (killed if it does not end by itself within a minute)."""
        try:
            self.process.stdin.close()
            self.process.wait(timeout=60)
        except (OSError, subprocess.TimeoutExpired):
            self.process.kill()
            self.process.wait()


def exported_revision(revision: str, folder: Path) -> Path:
    """The oip_drake package of git ``revision`` of this script's repository, unpacked in a new
    folder inside ``folder``. Raises ValueError for a revision git does not know."""
    if revision.startswith("-"):
        raise ValueError(f"{revision!r} is not a revision")
    check = subprocess.run(
        ["git", "-C", str(REPOSITORY), "rev-parse", "--verify", "--quiet", f"{revision}^{{commit}}"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    if check.returncode != 0:
        raise ValueError(f"{revision!r} is not a commit of {REPOSITORY}")
    folder = Path(tempfile.mkdtemp(dir=folder))
    archive = folder / "package.tar"
    with open(archive, "wb") as out:
        command = ["git", "-C", str(REPOSITORY), "archive", check.stdout.strip(), "oip_drake"]
        subprocess.run(command, stdout=out, check=True)
    with tarfile.open(archive) as tar:
        if hasattr(tarfile, "data_filter"):  # Python >= 3.11.4
            tar.extractall(folder / "package", filter="data")
        else:
            tar.extractall(folder / "package")
    return folder / "package"


def percentile(values: list[float], q: float) -> float:
    import numpy as np

    return float(np.percentile(values, q))


def compare(baseline_path: Path, candidate_path: Path, horizon: int, runs: int) -> dict:
    """Runs both versions in turns; returns the figures (times in ms)."""
    versions = []
    try:
        for label, path in (("baseline", baseline_path), ("candidate", candidate_path)):
            versions.append(Version(label, path, horizon))
        times = {version.label: [] for version in versions}
        for run in range(runs):
            for version in versions:
                version.ask("start", "started")
            for step in range(horizon):
                order = versions if (step + run) % 2 == 0 else versions[::-1]
                for version in order:
                    seconds = float(version.ask("update"))
                    if step > 0:  # the first update of a run is cold, as in the bench
                        times[version.label].append(1e3 * seconds)
        digests = {version.label: version.ask("digest") for version in versions}
    finally:
        for version in versions:
            version.close()
    ratios = [new / old for old, new in zip(times["baseline"], times["candidate"], strict=True)]
    figures = {
        label: {"median_ms": percentile(values, 50), "p95_ms": percentile(values, 95)}
        for label, values in times.items()
    }
    figures["ratio"] = {
        "median": percentile(ratios, 50),
        "q25": percentile(ratios, 25),
        "q75": percentile(ratios, 75),
        "pairs": len(ratios),
    }
    figures["identical_inputs"] = versions[0].inputs == versions[1].inputs
    figures["identical_results"] = digests["baseline"] == digests["candidate"]
    return figures


def package_folder(parser: argparse.ArgumentParser, option: str, folder: str) -> Path:
    """``folder`` resolved, after checking that it holds an oip_drake package."""
    path = Path(folder).resolve()
    if not (path / "oip_drake" / "__init__.py").is_file():
        parser.error(f"{option}: {path} holds no oip_drake package (no oip_drake/__init__.py)")
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    baseline = parser.add_mutually_exclusive_group(required=True)
    baseline.add_argument("--baseline-rev", help="a git revision of this repository to compare against")
    baseline.add_argument("--baseline", help="a folder holding the oip_drake package to compare against")
    candidate = parser.add_mutually_exclusive_group()
    candidate.add_argument("--candidate-rev", help="a git revision to time (default: the working tree)")
    candidate.add_argument("--candidate", help="a folder holding the oip_drake package to time")
    parser.add_argument("--horizon", type=int, default=100, help="T in steps (default: 100, R2's)")
    parser.add_argument("--runs", type=int, default=3, help="how many runs of the scenario (default: 3)")
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    arguments = parser.parse_args(argv)
    if arguments.horizon < 2 or arguments.runs < 1:
        parser.error("--horizon must be >= 2 and --runs >= 1")
    with tempfile.TemporaryDirectory() as folder:
        paths = []
        for revision, given, option in (
            (arguments.baseline_rev, arguments.baseline, "--baseline"),
            (arguments.candidate_rev, arguments.candidate, "--candidate"),
        ):
            if revision:
                try:
                    paths.append(exported_revision(revision, Path(folder)))
                except ValueError as error:
                    parser.error(f"{option}-rev: {error}")
            else:
                paths.append(package_folder(parser, option, given or str(REPOSITORY)))
        try:
            figures = compare(*paths, arguments.horizon, arguments.runs)
        except RuntimeError as error:  # a worker failed; its own traceback went to stderr
            print(f"{parser.prog}: error: {error}", file=sys.stderr)
            return 1
    for label in ("baseline", "candidate"):
        row = figures[label]
        print(f"{label:9s}  median {row['median_ms']:6.2f} ms  p95 {row['p95_ms']:6.2f} ms")
    ratio = figures["ratio"]
    print(
        f"candidate / baseline, paired per update: median {ratio['median']:.3f} "
        f"(quartiles {ratio['q25']:.3f} - {ratio['q75']:.3f}, {ratio['pairs']} pairs)"
    )
    if arguments.json:
        Path(arguments.json).write_text(json.dumps(figures, indent=2))
    if not figures["identical_inputs"]:
        print("note: the two versions simulated different observed states (their agents differ)")
    print(f"identical results: {'yes' if figures['identical_results'] else 'no'}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == WORKER_FLAG:
        worker(int(sys.argv[2]))
    else:
        sys.exit(main())
