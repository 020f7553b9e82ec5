"""A small Monte-Carlo study on a local Dask cluster: R2 from random initial guesses.

    pip install -e ".[dask]"
    python examples/monte_carlo_dask.py [--trials 8] [--workers 2]

Each trial simulates scenario R2 (two goal switches) with the estimator's non-goal parameters
guessed within +-25 % of the truth (a different random guess per trial) and returns the final
goal error. The trials run as tasks of a ``dask.distributed.LocalCluster`` of worker processes;
for a real cluster, pass its scheduler address instead (``Client("tcp://host:8786")``; the workers
need oip-drake installed). The paper's built-in studies run on a cluster the same way:

    from oip_drake.experiments import run_study
    run_study("two-switches", 100, "out/two-switches", executor=client.get_executor())

Without dask installed the script says so and exits with status 0.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def trial(index: int) -> dict:
    """One simulation of R2 with random initial guess ``index``; its final errors and skips."""
    from oip_drake.diagrams import simulate
    from oip_drake.scenarios import reference_scenario

    scenario = reference_scenario("r2").with_overrides(
        name=f"r2-guess-{index}", initial_guess={"relative_spread": 0.25, "seed": index}
    )
    results = simulate(scenario)
    return {
        "trial": index,
        "err13": float(results.goal_error[-1]),
        "err3": float(results.goal_position_error[-1]),
        "skipped": sum(status.startswith("skipped") for status in results.status),
    }


def main(argv: list[str]) -> int:
    """Runs the study; returns the process exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=8, help="random initial guesses (default: 8)")
    parser.add_argument("--workers", type=int, default=2, help="Dask worker processes (default: 2)")
    arguments = parser.parse_args(argv)
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        print('monte_carlo_dask: dask is not installed; install it with: pip install -e ".[dask]"')
        return 0
    with (
        LocalCluster(n_workers=arguments.workers, threads_per_worker=1, processes=True) as cluster,
        Client(cluster) as client,
    ):
        futures = client.map(trial, range(arguments.trials))
        records = sorted(client.gather(futures), key=lambda record: record["trial"])
    for record in records:
        print(f"trial {record['trial']}: err13 {record['err13']:.4g}, err3 {record['err3']:.4g}, "
              f"{record['skipped']} updates skipped")  # fmt: skip
    errors = np.array([record["err13"] for record in records])
    print(f"{len(records)} trials: final err13 mean {errors.mean():.4g}, median {np.median(errors):.4g}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
