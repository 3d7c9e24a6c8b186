"""Reference mode reproduces the original AB3DMOT KITTI evaluation on the shared train split:
every number of its JSON (counts exactly, fractions to the 4 printed decimals) and every
per-threshold line of its printout."""

from __future__ import annotations

import json
import re

import pytest

from nodes.evaluator.config import EvalConfig
from nodes.evaluator.offline import evaluate_kitti

RUNS = ("ab3dmot_ego_off", "ab3dmot_ego_orbslam3")
SETTINGS = ("3D_0.25", "3D_0.5", "3D_0.7", "2D_0.5")
FAST = {("ab3dmot_ego_off", "3D_0.25"), ("ab3dmot_ego_orbslam3", "2D_0.5"), ("ab3dmot_ego_orbslam3", "3D_0.7")}
LINE_COLUMNS = (
    "sMOTA",
    "MOTA",
    "MOTP",
    "MT",
    "ML",
    "IDS",
    "FRAG",
    "F1",
    "precision",
    "recall",
    "FAR",
    "TP",
    "FP",
    "FN",
)
COUNTS = {"IDS", "FRAG", "TP", "FP", "FN"}


def _cases():
    for run in RUNS:
        for setting in SETTINGS:
            marks = () if (run, setting) in FAST else (pytest.mark.full,)
            yield pytest.param(run, setting, marks=marks, id=f"{run}-{setting}")


def parse_printout(path) -> dict[str, list[list[str]]]:
    """Per class: [threshold, recall, sMOTA, MOTA, MOTP, MT, ML, IDS, FRAG, F1, Prec, Recall, FAR, TP, FP, FN] as printed."""
    out, cls = {}, None
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines):
        m = re.match(r"Evaluate Object Class: (\w+)", line)
        if m:
            cls = m.group(1).lower()
            out[cls] = []
        m = re.search(r"evaluation with confidence threshold (\S+), recall ([0-9.]+)=", line)
        if m:
            out[cls].append([m.group(1), m.group(2)] + lines[i + 2].split())
    return out


def printed(record: dict) -> list[str]:
    """A curve record formatted as the script prints it."""
    cells = ["%f" % record["threshold"], "%f" % record["recall_target"]]
    cells += ["%d" % record[k] if k in COUNTS else "%.4f" % record[k] for k in LINE_COLUMNS]
    return cells


@pytest.fixture(scope="module")
def evaluations(kitti_root):
    cache = {}

    def get(run, setting):
        if (run, setting) not in cache:
            kind, threshold = setting.split("_")
            config = EvalConfig.reference(kind.lower(), float(threshold))
            cache[(run, setting)] = evaluate_kitti(kitti_root, kitti_root / "reference" / run / "data_0", config=config)
        return cache[(run, setting)]

    return get


@pytest.mark.parametrize("run,setting", list(_cases()))
def test_reference_json_reproduced(kitti_root, evaluations, run, setting):
    reference = json.loads((kitti_root / "reference" / run / "metrics" / f"{setting}.json").read_text())
    ours = evaluations(run, setting).metrics
    assert set(ours) == set(reference)
    for cls, expected in reference.items():
        assert set(ours[cls]) == set(expected), cls
        for key, value in expected.items():
            got = ours[cls][key]
            if isinstance(value, int):
                assert got == value and isinstance(got, int), (cls, key, got, value)
            elif key == "best_thr":
                assert round(got, 6) == value, (cls, key, got, value)
            else:
                assert round(got, 4) == value, (cls, key, got, value)


@pytest.mark.parametrize("run,setting", list(_cases()))
def test_reference_printout_lines_reproduced(kitti_root, evaluations, run, setting):
    reference = parse_printout(kitti_root / "reference" / run / "metrics" / f"{setting}.stdout.txt")
    curves = evaluations(run, setting).curves
    assert set(curves) == set(reference)
    for cls, lines in reference.items():
        assert len(lines) > 0
        assert [printed(r) for r in curves[cls]] == lines, cls
