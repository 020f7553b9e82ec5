"""The options of the benchmark, defined once for ``oip-drake bench`` and ``python -m oip_drake.bench``.

Kept apart from :mod:`oip_drake.bench` so that building the CLI's parser loads no numpy: the
benchmark pins the BLAS thread count before numpy is first imported.
"""

from __future__ import annotations

import argparse


def _scenario_count(text: str) -> int:
    """An integer >= 0 (argparse type of ``--memory-soak``)."""
    try:
        count = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if count < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {count}")
    return count


def add_bench_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the benchmark's options to ``parser``."""
    parser.add_argument(
        "--no-snopt", action="store_true", help="skip the Newton-vs-SNOPT comparison (default: off)"
    )
    parser.add_argument("--no-cold", action="store_true", help="skip the cold OCP solves (default: off)")
    parser.add_argument(
        "--memory-soak",
        type=_scenario_count,
        default=0,
        metavar="N",
        help="also run N scenarios in a row and report memory (default: 0, off)",
    )
    parser.add_argument(
        "--json", metavar="FILE", help="also write the figures to FILE as JSON (default: none)"
    )
