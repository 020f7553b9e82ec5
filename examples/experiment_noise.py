"""The paper's `noise` study, the same as `oip-drake experiment noise ...`.

Usage: python examples/experiment_noise.py [--trials N] [--out DIR]
       [--workers K] [--resume] [--seed S]

Writes the trial files, figures and summary table (summary.json, summary.md) into --out
(default: out/experiments/noise).
"""

import sys

from oip_drake.cli import main

if __name__ == "__main__":
    sys.exit(main(["experiment", "noise", *sys.argv[1:]]))
