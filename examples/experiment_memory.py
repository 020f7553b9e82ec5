"""The paper's `memory` study, the same as `oip-drake experiment memory ...`.

Usage: python examples/experiment_memory.py [--trials N] [--out DIR]
       [--workers K] [--resume] [--seed S]

Writes the trial files, figures and summary table (summary.json, summary.md) into --out
(default: out/experiments/memory).
"""

import sys

from oip_drake.cli import main

if __name__ == "__main__":
    sys.exit(main(["experiment", "memory", *sys.argv[1:]]))
