"""The study ``timing``: the estimator's per-update wall time, both methods, on the R2 schedule."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from oip_drake.experiments.base import SAMPLE_PERIOD
from oip_drake.experiments.summaries import Summary, method_label
from oip_drake.experiments.switching import SwitchingExperiment


class TimingExperiment(SwitchingExperiment):
    """Per-update wall time of both methods on the R2 schedule."""

    name = "timing"
    description = (
        "per-update time on the R2 schedule (T = 100, switches at 20 and 60), +-25 % guesses, shifting "
        "horizon vs OCIL, with the OCP / PDP / filter split"
    )
    schedule = ((0, (2.0, 10.0, 1.0)), (20, (10.0, 5.0, 1.0)), (60, (10.0, 10.0, 1.0)))
    horizon = 100
    trajectory_trials = 0

    def summarize(self, records: dict[str, list[dict]], out_dir: Path, quick: bool) -> Summary:
        from oip_drake import plotting

        summary = Summary()
        rows, samples, per_step, split = [], {}, {}, {}
        for method, trials in records.items():
            timing = {
                key: np.array([[np.nan if v is None else v for v in r["timing"][key][1:]] for r in trials])
                for key in ("update_seconds", "ocp_seconds", "pdp_seconds", "filter_seconds")
            }
            updates = timing["update_seconds"]
            flat = updates[np.isfinite(updates)]
            label = method_label(method)
            samples[label] = flat
            per_step[label] = (np.arange(1, updates.shape[1] + 1), np.nanmedian(updates, axis=0))
            parts = [1e3 * np.nanmean(timing[k]) for k in ("ocp_seconds", "pdp_seconds", "filter_seconds")]
            split[label] = dict(zip(("OCP", "PDP", "filter"), parts, strict=True))
            rows.append([
                label, flat.size, f"{1e3 * np.median(flat):.1f}", f"{1e3 * np.mean(flat):.1f}",
                f"{1e3 * np.percentile(flat, 95):.1f}", f"{1e3 * np.max(flat):.0f}",
                f"{100 * np.mean(flat > SAMPLE_PERIOD):.2f} %",
                f"{parts[0]:.1f} / {parts[1]:.1f} / {parts[2]:.2f}",
            ])  # fmt: skip
            summary.numbers[method] = {
                "median_ms": float(1e3 * np.median(flat)), "p95_ms": float(1e3 * np.percentile(flat, 95)),
                "over_period_fraction": float(np.mean(flat > SAMPLE_PERIOD)),
            }  # fmt: skip
        if not quick:
            rows.append(["reference code, this machine, R2 / R3", "", "105-108 / 180", "", "", "", "", ""])
            rows.append(["paper (desktop i9)", "", "", "60 +- 4", "", "", "", ""])
        summary.tables.append((
            "Per-update wall time (ms) of the estimator, all updates k >= 1 of all trials",
            ["method", "updates", "median", "mean", "p95", "max", "> 150 ms", "mean OCP / PDP / filter"],
            rows,
        ))  # fmt: skip
        summary.figures.append(
            plotting.plot_timing(samples, per_step, SAMPLE_PERIOD, out_dir / "timing.png", split)
        )
        summary.notes.append(
            "Measured inside the worker processes while the study ran with --workers 2 on a 2-vCPU "
            "machine shared with other jobs (one BLAS thread per worker)."
        )
        return summary
