"""Presenting an Evaluation: the papers' table, the JSON file and recall curves (PNG)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from nodes.evaluator.engine import Evaluation
from pipeline.formats.kitti import write_text_atomic

TABLE_FRACTIONS = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP")
TABLE_COUNTS = ("IDS", "FRAG", "FP", "FN")
CURVE_METRICS = (
    ("MOTA", "MOTA"),
    ("sMOTA", "sMOTA"),
    ("MOTP", "MOTP"),
    ("precision", "Precision"),
    ("FP", "False positives"),
    ("FN", "False negatives"),
)


def table_rows(evaluation: Evaluation) -> list[tuple[str, list]]:
    """(name, values) per class and an "overall" row: fractions averaged over the classes, counts summed."""
    rows = [(c, [m.get(k) for k in TABLE_FRACTIONS + TABLE_COUNTS]) for c, m in evaluation.metrics.items()]
    if len(rows) > 1:
        overall = []
        for i, key in enumerate(TABLE_FRACTIONS + TABLE_COUNTS):
            values = [v[i] for _, v in rows]
            if any(v is None or not math.isfinite(v) for v in values):
                overall.append(None)
            elif key in TABLE_COUNTS:
                overall.append(sum(values))
            else:
                overall.append(sum(values) / len(values))
        rows.append(("overall", overall))
    return rows


def format_value(key: str, value) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:d}" if key in TABLE_COUNTS else f"{100.0 * value:.2f}"


def json_ready(evaluation: Evaluation) -> dict:
    """The per-class metrics with non-finite numbers as null (strict JSON)."""

    def clean(v):
        return None if isinstance(v, float) and not math.isfinite(v) else v

    return {c: {k: clean(v) for k, v in m.items()} for c, m in evaluation.metrics.items()}


def write_json(evaluation: Evaluation, path) -> None:
    write_text_atomic(path, json.dumps(json_ready(evaluation), indent=1) + "\n")


def write_plots(evaluation: Evaluation, folder, suffix: str) -> list[Path]:
    """One PNG per class and metric: the metric at each recall threshold against the recall reached;
    and per class one summary figure with all of its curves (`summary_<class>_<suffix>.png`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for cls, curve in evaluation.curves.items():
        recall = [r["recall"] for r in curve]
        for key, label in CURVE_METRICS:
            fig, ax = plt.subplots(figsize=(5, 4))
            ax.plot(recall, [r[key] for r in curve], marker="o", markersize=3)
            ax.set_xlabel("Recall")
            ax.set_ylabel(label)
            ax.set_xlim(0.0, 1.0)
            if key not in ("FP", "FN"):
                ax.set_ylim(min(0.0, *[r[key] for r in curve if r[key] is not None]) if curve else 0.0, 1.0)
            ax.set_title(f"{cls} ({suffix})")
            ax.grid(True, alpha=0.3)
            fig.tight_layout()
            path = folder / f"{key}_recall_curve_{cls}_{suffix}.png"
            fig.savefig(path, dpi=100)
            plt.close(fig)
            written.append(path)
        written.append(write_summary_plot(cls, curve, evaluation.metrics.get(cls, {}), folder, suffix))
    return written


def write_summary_plot(cls: str, curve: list[dict], metrics: dict, folder: Path, suffix: str) -> Path:
    """All recall curves of one class in one figure, with its integral and best-threshold numbers."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(10.5, 6.0))
    recall = [r["recall"] for r in curve]
    for ax, (key, label) in zip(axes.ravel(), CURVE_METRICS):
        values = [r[key] for r in curve]
        ax.plot(recall, values, marker="o", markersize=2.5, lw=1.2)
        ax.set_title(label, fontsize=10)
        ax.set_xlim(0.0, 1.0)
        if key not in ("FP", "FN"):
            ax.set_ylim(min([0.0, *[v for v in values if v is not None]]), 1.0)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=8)
    for ax in axes[1]:
        ax.set_xlabel("Recall", fontsize=9)
    numbers = "  ".join(f"{k} {format_value(k, metrics.get(k))}" for k in TABLE_FRACTIONS + ("IDS", "FRAG"))
    fig.suptitle(f"{cls} ({suffix}): {numbers}", fontsize=10)
    fig.tight_layout()
    path = Path(folder) / f"summary_{cls}_{suffix}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
