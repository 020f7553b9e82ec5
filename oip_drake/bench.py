"""Benchmark: per-update time of the estimator and Newton-vs-SNOPT OCP solve times.

Run as ``oip-drake bench`` or ``python -m oip_drake.bench``. Timing is single-threaded: the
BLAS thread count is pinned to 1 before numpy loads (when this module is the entry point).
Reports median, p95 and max, since shared machines are noisy.
"""

from __future__ import annotations

import os

for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402

from oip_drake.agent import simulate_agent  # noqa: E402
from oip_drake.estimator import FilterSettings, ShiftingHorizonEstimator  # noqa: E402
from oip_drake.models import get_model  # noqa: E402
from oip_drake.ocp import NewtonOCPSolver, NewtonOptions  # noqa: E402

R2_SCHEDULE = [(0, (2, 10, 1)), (20, (10, 5, 1)), (60, (10, 10, 1))]
R3_SCHEDULE = [(0, (2, 10, 1)), (50, (10, 8, 1)), (80, (0, 5, 1))]


@dataclass
class EstimatorRun:
    name: str
    total: np.ndarray  # seconds per update
    ocp: np.ndarray
    pdp: np.ndarray
    filter: np.ndarray
    iterations: np.ndarray
    final_goal_error: float


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    from importlib.metadata import PackageNotFoundError, version

    try:
        drake_version = version("drake")
    except PackageNotFoundError:
        drake_version = "unknown"
    return (
        f"{cpu}, {os.cpu_count()} logical cores, Python {platform.python_version()}, "
        f"drake {drake_version}, numpy {np.__version__}, OPENBLAS_NUM_THREADS="
        f"{os.environ.get('OPENBLAS_NUM_THREADS')}"
    )


def run_estimator(name: str, horizon: int, memory: int | None, schedule, convention: str) -> EstimatorRun:
    model = get_model("quadrotor")
    states, _ = simulate_agent(model, 0.15, horizon, model.default_theta(), schedule)
    theta0 = model.default_theta().copy()
    theta0[model.parameter_layout.goal_slice] = model.default_goal_guess()
    estimator = ShiftingHorizonEstimator(
        model, dt=0.15, horizon=horizon, memory=memory, initial_theta=theta0,
        filter_settings=FilterSettings.from_scalars(model), residual_convention=convention,
    )  # fmt: skip
    reports = [estimator.update(states[k]) for k in range(horizon)][1:]
    goal = model.goal_from_position(schedule[-1][1])

    def column(key):
        return np.array([report.timings[key] for report in reports])

    return EstimatorRun(
        name=name,
        total=column("total"),
        ocp=column("ocp"),
        pdp=column("pdp"),
        filter=column("filter"),
        iterations=np.array([report.solver_iterations for report in reports]),
        final_goal_error=float(np.sum((reports[-1].goal - goal) ** 2)),
    )


def _ms(values: np.ndarray) -> str:
    return (
        f"{1e3 * np.median(values):7.2f} {1e3 * np.percentile(values, 95):7.2f} {1e3 * np.max(values):7.2f}"
    )


def solver_comparison(horizons=(20, 50), repeats: int = 3) -> list[tuple[int, float, float, float]]:
    """(N, Newton median s, SNOPT median s, max |u difference|) for cold solves from hover."""
    from oip_drake.ocp_program import MathematicalProgramOCPSolver

    model = get_model("quadrotor")
    theta = model.default_theta()
    theta[model.parameter_layout.goal_slice] = model.goal_from_position((2, 10, 1))
    x0 = model.default_initial_state()
    newton = NewtonOCPSolver(model, 0.15, NewtonOptions(gradient_tolerance=1e-9))
    snopt = MathematicalProgramOCPSolver(model, 0.15, solver="snopt")
    rows = []
    for horizon in horizons:
        newton_times, snopt_times = [], []
        for _ in range(repeats):
            tic = time.perf_counter()
            ours = newton.solve(theta, x0, horizon)
            newton_times.append(time.perf_counter() - tic)
            tic = time.perf_counter()
            theirs = snopt.solve(theta, x0, horizon)
            snopt_times.append(time.perf_counter() - tic)
        difference = float(np.max(np.abs(ours.controls - theirs.controls)))
        rows.append((horizon, float(np.median(newton_times)), float(np.median(snopt_times)), difference))
    return rows


def resident_megabytes() -> float:
    """This process's resident set size now (Linux), else its peak so far, in MB."""
    try:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def memory_soak(scenarios) -> list[float]:
    """Simulates each scenario in turn (Drake diagram and Simulator, one process); returns the
    resident size in MB after each, to show that consecutive runs do not accumulate memory."""
    import gc

    from oip_drake.diagrams import simulate

    sizes = []
    for scenario in scenarios:
        simulate(scenario)
        gc.collect()
        sizes.append(resident_megabytes())
    return sizes


def _soak_report(runs: int) -> None:
    from oip_drake.scenarios import reference_scenario

    names = ("r2", "r4")
    scenarios = [reference_scenario(names[i % 2]).with_overrides(name=f"soak-{i}") for i in range(runs)]
    tic = time.perf_counter()
    sizes = memory_soak(scenarios)
    print(f"\nmemory soak: {runs} scenarios (R2 and R4 alternating) in one process, "
          f"{time.perf_counter() - tic:.0f} s")  # fmt: skip
    print("resident MB after each: " + " ".join(f"{size:.0f}" for size in sizes))
    print(f"growth from the first to the last: {sizes[-1] - sizes[0]:+.1f} MB")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="oip-drake bench", description=__doc__.splitlines()[0])
    parser.add_argument("--no-snopt", action="store_true", help="skip the Newton-vs-SNOPT comparison")
    parser.add_argument(
        "--memory-soak",
        type=int,
        default=0,
        metavar="N",
        help="also run N scenarios in a row and report memory",
    )
    arguments = parser.parse_args(argv)
    print(f"machine: {machine_description()}")
    runs = [
        run_estimator("R2 paper", 100, 10, R2_SCHEDULE, "paper"),
        run_estimator("R2 reference-code", 100, 10, R2_SCHEDULE, "reference-code"),
        run_estimator("R4 paper", 120, 10, R3_SCHEDULE, "paper"),
    ]
    print("\nper-update time in ms (median p95 max); OCP / PDP / filter medians; Newton iterations")
    print(f"{'scenario':20s} {'total':>23s}   {'ocp':>6s} {'pdp':>6s} {'filter':>6s}  iters  final err13")
    for run in runs:
        split = " ".join(f"{1e3 * np.median(values):6.2f}" for values in (run.ocp, run.pdp, run.filter))
        tail = f"{np.mean(run.iterations):5.2f}  {run.final_goal_error:.4g}"
        print(f"{run.name:20s} {_ms(run.total)}   {split}  {tail}")
    if not arguments.no_snopt:
        print("\ncold OCP solve from hover to (2, 10, 1), median of 3 (s)")
        print(f"{'N':>4s} {'Newton':>9s} {'SNOPT':>9s} {'speed-up':>9s} {'max |du|':>10s}")
        for horizon, newton_time, snopt_time, difference in solver_comparison():
            print(
                f"{horizon:4d} {newton_time:9.4f} {snopt_time:9.4f} {snopt_time / newton_time:8.1f}x "
                f"{difference:10.2e}"
            )
    if arguments.memory_soak > 0:
        _soak_report(arguments.memory_soak)
    return 0


if __name__ == "__main__":
    sys.exit(main())
