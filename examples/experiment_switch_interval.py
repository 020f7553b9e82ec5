"""The paper's `switch-interval` study, the same as `oip-drake experiment switch-interval ...`.

Usage: python examples/experiment_switch_interval.py [--trials N] [--out DIR]
       [--workers K] [--resume] [--seed S]

Writes the trial files, figures and summary table (summary.json, summary.md) into --out
(default: out/experiments/switch-interval).
"""

import sys

from oip_drake.cli import main

if __name__ == "__main__":
    sys.exit(main(["experiment", "switch-interval", *sys.argv[1:]]))
