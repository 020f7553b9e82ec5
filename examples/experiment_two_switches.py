"""The paper's `two-switches` study, the same as `oip-drake experiment two-switches ...`.

Usage: python examples/experiment_two_switches.py [--trials N] [--out DIR]
       [--workers K] [--resume] [--seed S]

Writes the trial files, figures and summary table (summary.json, summary.md) into --out
(default: out/experiments/two-switches).
"""

import sys

from oip_drake.cli import main

if __name__ == "__main__":
    sys.exit(main(["experiment", "two-switches", *sys.argv[1:]]))
