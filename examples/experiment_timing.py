"""The paper's `timing` study, the same as `oip-drake experiment timing ...`.

Usage: python examples/experiment_timing.py [--trials N] [--out DIR]
       [--workers K] [--resume] [--seed S]

Writes the trial files, figures and summary table (summary.json, summary.md) into --out
(default: out/experiments/timing).
"""

import sys

from oip_drake.cli import main

if __name__ == "__main__":
    sys.exit(main(["experiment", "timing", *sys.argv[1:]]))
