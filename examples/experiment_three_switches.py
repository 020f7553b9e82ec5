"""The paper's `three-switches` study, the same as `oip-drake experiment three-switches ...`.

Usage: python examples/experiment_three_switches.py [--trials N] [--out DIR]
       [--workers K] [--resume] [--seed S]

Writes the trial files, figures and summary table (summary.json, summary.md) into --out
(default: out/experiments/three-switches).
"""

import sys

from oip_drake.cli import main

if __name__ == "__main__":
    sys.exit(main(["experiment", "three-switches", *sys.argv[1:]]))
