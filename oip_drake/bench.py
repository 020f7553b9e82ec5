"""Benchmark: per-update time of the estimator, cold OCP solves and Newton-vs-SNOPT solve times.

Run as ``oip-drake bench`` or ``python -m oip_drake.bench``. Timing is single-threaded: the
BLAS thread count is pinned to 1 before numpy loads (when this module is the entry point).
Reports median, p95, p99 and max, since shared machines are noisy. ``--json FILE`` writes the
figures as ``{"machine", "cpu_share", "load_average", "updates": {label: {median_ms, p95_ms, p99_ms,
max_ms, ocp_ms, pdp_ms, filter_ms, iterations}}, "cold_solves": [{start, horizon, iterations,
converged, seconds}]}``. ``cpu_share`` is the share of the estimator runs' wall time this process
ran on a CPU (about 1 on an idle machine; lower when other processes took turns on its core), and
``load_average`` the system's 1, 5 and 15 minute load averages at their end (null where the OS has
none): both say how much other processes took its CPU. Neither sees a slowdown while the process
runs (a busy sibling hyperthread, shared caches, clock speed).
"""

from __future__ import annotations

import os

for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402

from oip_drake.agent import simulate_agent  # noqa: E402
from oip_drake.bench_options import add_bench_arguments  # noqa: E402
from oip_drake.estimator import FilterSettings, ShiftingHorizonEstimator  # noqa: E402
from oip_drake.models import get_model  # noqa: E402
from oip_drake.ocp import NewtonOCPSolver, NewtonOptions  # noqa: E402
from oip_drake.outputs import writable_file  # noqa: E402

R2_SCHEDULE = [(0, (2, 10, 1)), (20, (10, 5, 1)), (60, (10, 10, 1))]
R3_SCHEDULE = [(0, (2, 10, 1)), (50, (10, 8, 1)), (80, (0, 5, 1))]


@dataclass
class EstimatorRun:
    """The timings of one estimator run, per update k >= 1.

    Args:
        name: the run's label in the tables.
        total: the seconds of each update.
        ocp: the seconds of its OCP solve ...
        pdp: ... of PDP ...
        filter: ... and of the filter step.
        iterations: the Newton iterations of each update's solve.
        final_goal_error: err13 after the last update.
    """

    name: str
    total: np.ndarray
    ocp: np.ndarray
    pdp: np.ndarray
    filter: np.ndarray
    iterations: np.ndarray
    final_goal_error: float


def machine_description() -> str:
    """One line on the machine the figures come from: CPU, cores, Python, drake and numpy
    versions and the BLAS thread setting."""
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


#: Below this share of wall time on a CPU, the bench says that other processes slowed it down.
BUSY_CPU_SHARE = 0.95


def load_average() -> list[float] | None:
    """The system's 1, 5 and 15 minute load averages, or None where the OS does not report them."""
    try:
        return [float(value) for value in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def cpu_share_report(cpu_share: float, load: list[float] | None) -> str:
    """The lines that say how much of the estimator runs' wall time the bench had a CPU
    (``cpu_share``, 0..1), with the 1, 5 and 15 minute ``load`` averages (None: not shown), and
    a warning below :data:`BUSY_CPU_SHARE`."""
    line = f"the estimator runs had a CPU for {100 * cpu_share:.1f} % of their wall time"
    if load is not None:
        line += f" (load average over 1 / 5 / 15 min: {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f})"
    if cpu_share < BUSY_CPU_SHARE:
        line += (
            f"\n  below {100 * BUSY_CPU_SHARE:.0f} %: other processes took the CPU for part of the time, so "
            "these timings are slower than an idle machine's"
        )
    return line


def run_estimator(name: str, horizon: int, memory: int | None, schedule, convention: str) -> EstimatorRun:
    """Times the estimator on the quadrotor fed the agent's exact states (no noise, goal guess the
    origin, true non-goal parameters).

    Args:
        name: the run's label.
        horizon: T in steps.
        memory: T_m, or None for the full horizon.
        schedule: the agent's goal schedule, (step, goal position) pairs.
        convention: the residual convention ("paper" or "reference-code").
    """
    model = get_model("quadrotor")
    states, _ = simulate_agent(model, 0.15, horizon, model.default_theta(), schedule)
    theta0 = model.theta_with_goal(model.default_theta(), model.default_goal_guess())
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


def update_figures(run: EstimatorRun) -> dict[str, float]:
    """The per-update figures of one run, in milliseconds (the ``--json`` contract)."""
    total = 1e3 * run.total
    return {
        "median_ms": float(np.median(total)),
        "p95_ms": float(np.percentile(total, 95)),
        "p99_ms": float(np.percentile(total, 99)),
        "max_ms": float(np.max(total)),
        "ocp_ms": float(1e3 * np.median(run.ocp)),
        "pdp_ms": float(1e3 * np.median(run.pdp)),
        "filter_ms": float(1e3 * np.median(run.filter)),
        "iterations": float(np.mean(run.iterations)),
    }


#: Cold-solve starts: the initial controls as multiples of hover thrust, or normal noise of
#: this sigma on all 13 entries of the hover state (the quaternion not renormalised).
COLD_STARTS = {"hover": 1.0, "zero-thrust": 0.0, "double-hover": 2.0}
NOISY_STARTS = {"noisy-0.2": 0.2, "noisy-0.5": 0.5}
COLD_SEED = 0


def r3_theta_at(step: int) -> tuple[np.ndarray, np.ndarray]:
    """The theta R3's estimator (OCIL, reference-code convention) holds before its update at
    ``step``, and R3's initial state: the data of the stiff late OCPs of that scenario."""
    model = get_model("quadrotor")
    states, _ = simulate_agent(model, 0.15, 120, model.default_theta(), R3_SCHEDULE)
    theta0 = model.theta_with_goal(model.default_theta(), model.default_goal_guess())
    estimator = ShiftingHorizonEstimator(
        model, dt=0.15, horizon=120, memory=None, initial_theta=theta0,
        filter_settings=FilterSettings.from_scalars(model), residual_convention="reference-code",
    )  # fmt: skip
    for k in range(step):
        estimator.update(states[k])
    return estimator.state.theta.copy(), states[0]


def cold_solves(max_iterations: int = 200) -> list[dict]:
    """Cold Newton solves (N = 100, true theta, goal (2, 10, 1); "r3-k105": N = 120) from each
    start of :data:`COLD_STARTS` and :data:`NOISY_STARTS`, at most ``max_iterations`` each; one
    row (the ``--json`` ``cold_solves`` entry) per start."""
    model = get_model("quadrotor")
    theta = model.theta_with_goal(model.default_theta(), model.goal_from_position((2, 10, 1)))
    x0 = model.default_initial_state()
    hover = model.nominal_input(theta)
    rng = np.random.default_rng(COLD_SEED)
    cases = [(name, theta, x0, factor * hover, 100) for name, factor in COLD_STARTS.items()]
    cases += [
        (name, theta, x0 + rng.normal(0.0, sigma, x0.shape), hover, 100)
        for name, sigma in NOISY_STARTS.items()
    ]
    r3_theta, r3_x0 = r3_theta_at(105)
    cases.append(("r3-k105", r3_theta, r3_x0, model.nominal_input(r3_theta), 120))
    solver = NewtonOCPSolver(model, 0.15, NewtonOptions(max_iterations=max_iterations))
    rows = []
    for name, case_theta, start, controls, horizon in cases:
        tic = time.perf_counter()
        solution = solver.solve(case_theta, start, horizon, initial_controls=np.tile(controls, (horizon, 1)))
        rows.append(
            {
                "start": name,
                "horizon": horizon,
                "iterations": solution.iterations,
                "converged": bool(solution.converged),
                "seconds": time.perf_counter() - tic,
            }
        )
    return rows


def solver_comparison(horizons=(20, 50), repeats: int = 3) -> list[tuple[int, float, float, float]]:
    """(N, Newton median s, SNOPT median s, max |u difference|) for cold solves from hover to
    (2, 10, 1), one row per N in ``horizons``, each the median of ``repeats`` solves."""
    from oip_drake.ocp_program import MathematicalProgramOCPSolver

    model = get_model("quadrotor")
    theta = model.theta_with_goal(model.default_theta(), model.goal_from_position((2, 10, 1)))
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
    """Simulates each of ``scenarios`` in turn (Drake diagram and Simulator, one process); returns
    the resident size in MB after each, to show that consecutive runs do not accumulate memory."""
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
    """``python -m oip_drake.bench``: parses ``argv`` (default: ``sys.argv[1:]``) and runs
    :func:`run`; returns the exit status."""
    parser = argparse.ArgumentParser(prog="oip-drake bench", description=__doc__.splitlines()[0])
    add_bench_arguments(parser)
    return run(parser.parse_args(argv))


def run(arguments: argparse.Namespace) -> int:
    """Runs the benchmark with the parsed ``arguments`` (the options of
    :func:`~oip_drake.bench_options.add_bench_arguments`); prints the tables, returns 0."""
    output = writable_file(arguments.json, "--json") if arguments.json else None
    machine = machine_description()
    print(f"machine: {machine}")
    wall, cpu = time.perf_counter(), time.process_time()
    runs = [
        run_estimator("R2 paper", 100, 10, R2_SCHEDULE, "paper"),
        run_estimator("R2 reference-code", 100, 10, R2_SCHEDULE, "reference-code"),
        run_estimator("R4 paper", 120, 10, R3_SCHEDULE, "paper"),
    ]
    cpu_share = (time.process_time() - cpu) / (time.perf_counter() - wall)
    figures = {
        "machine": machine,
        "cpu_share": cpu_share,
        "load_average": load_average(),
        "updates": {run.name: update_figures(run) for run in runs},
        "cold_solves": [],
    }
    print(cpu_share_report(cpu_share, figures["load_average"]))
    print("\nper-update time in ms (median p95 p99 max); OCP / PDP / filter medians; Newton iterations")
    header = "  ".join(f"{label:>6s}" for label in ("median", "p95", "p99", "max", "ocp", "pdp", "filter"))
    print(f"{'scenario':20s} {header}  iters  final err13")
    for run in runs:
        row = figures["updates"][run.name]
        keys = ("median_ms", "p95_ms", "p99_ms", "max_ms", "ocp_ms", "pdp_ms", "filter_ms")
        numbers = "  ".join(f"{row[key]:6.2f}" for key in keys)
        print(f"{run.name:20s} {numbers}  {row['iterations']:5.2f}  {run.final_goal_error:.4g}")
    if not arguments.no_cold:
        figures["cold_solves"] = cold_solves()
        print("\ncold Newton solves (true theta, goal (2, 10, 1); r3-k105: R3's theta at k = 105)")
        print(f"{'start':14s} {'N':>4s} {'iters':>6s} {'converged':>10s} {'seconds':>8s}")
        for row in figures["cold_solves"]:
            print(
                f"{row['start']:14s} {row['horizon']:4d} {row['iterations']:6d} "
                f"{row['converged']!s:>10s} {row['seconds']:8.3f}"
            )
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
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        with open(output, "w") as out:
            json.dump(figures, out, indent=2)
        print(f"\n{output}")  # the path written, as the other commands print theirs
    return 0


if __name__ == "__main__":
    sys.exit(main())
