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
    """One PNG per class and metric: the metric at each recall threshold against the recall reached."""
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
    return written
