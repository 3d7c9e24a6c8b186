"""`mot3d eval`: output files, and bad input named by file and line with a non-zero exit."""

from __future__ import annotations

import json

import pytest

from mot3d.cli import main

GT_ROWS = [
    "0 1 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.0 0.0",
    "1 1 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.0 0.0",
    "1 -1 DontCare -1 -1 -10 300 100 400 200 -1000 -1000 -1000 -10 -1 -1 -1",
]
RESULT_ROWS = [
    "0 7 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.0 0.0 3.5",
    "1 7 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.5 0.0 3.5",
    "1 8 Pedestrian 0 0 -1.5 500 100 540 200 1.7 0.6 0.8 5.0 1.6 12.0 0.0 1.0",
]


def _dataset(tmp_path, results_rows=RESULT_ROWS, seqs=("0000",)):
    data, results = tmp_path / "data", tmp_path / "results"
    (data / "label_02").mkdir(parents=True)
    results.mkdir()
    seqmap = []
    for seq in seqs:
        (data / "label_02" / f"{seq}.txt").write_text("\n".join(GT_ROWS) + "\n")
        seqmap.append(f"{seq} empty 000000 000002")
    (data / "seqmap.txt").write_text("\n".join(seqmap) + "\n")
    (results / "0000.txt").write_text("\n".join(results_rows) + "\n")
    return data, results


def _eval(capsys, data, results, *extra):
    code = main(["eval", "--data", str(data), "--results", str(results), *extra])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_json_and_plots_written(tmp_path, capsys):
    data, results = _dataset(tmp_path)
    out_json, plots = tmp_path / "m.json", tmp_path / "plots"
    code, stdout, _ = _eval(
        capsys, data, results, "--categories", "Car,Pedestrian", "--json", str(out_json), "--plots", str(plots)
    )
    assert code == 0
    metrics = json.loads(out_json.read_text())
    assert set(metrics) == {"car", "pedestrian"}
    car = metrics["car"]
    # 2 frames of one car (ry = 0: length along camera x), matched with IoU 1, then 1.3 / 2.3 after
    # 0.5 m along camera z, across its 1.8 m width
    assert (car["TP"], car["FP"], car["FN"], car["IDS"], car["GT_total"], car["TR_traj"]) == (2, 0, 0, 0, 2, 1)
    assert car["MOTA"] == 1.0 and car["MOTP"] == pytest.approx((1 + 1.3 / 2.3) / 2)
    assert metrics["pedestrian"]["FP"] == 1 and metrics["pedestrian"]["MOTA"] is None  # no pedestrian ground truth
    assert "sAMOTA" in stdout and "car" in stdout and "overall" in stdout
    assert len(list(plots.glob("*_recall_curve_*.png"))) == 12  # 6 curves x 2 classes
    assert sorted(p.name for p in plots.glob("summary_*.png")) == [
        "summary_car_3d_0.25.png",
        "summary_pedestrian_3d_0.25.png",
    ]


def test_reference_mode_json_matches_the_reference_file(kitti_root, tmp_path, capsys):
    out_json = tmp_path / "m.json"
    run = kitti_root / "reference" / "ab3dmot_ego_orbslam3"
    code, _, _ = _eval(
        capsys, kitti_root, run / "data_0", "--mode", "reference", "--iou", "2d", "--json", str(out_json)
    )
    assert code == 0
    ours, ref = json.loads(out_json.read_text()), json.loads((run / "metrics" / "2D_0.5.json").read_text())
    assert set(ours) == set(ref)
    for cls in ref:
        assert set(ours[cls]) == set(ref[cls])
        assert {
            k: round(v, 4) if isinstance(v, float) and k != "best_thr" else v
            for k, v in ours[cls].items()
            if k != "best_thr"
        } == {k: v for k, v in ref[cls].items() if k != "best_thr"}


@pytest.mark.parametrize(
    "rows,message,line",
    [
        (
            RESULT_ROWS + ["1 7 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.5 0.0 3.5"],
            "track id 7 occurs twice in frame 1",
            4,
        ),
        (RESULT_ROWS[:1] + ["1 7 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.5 0.0"], "expected 18 fields", 2),
        (
            RESULT_ROWS + ["1 9 Bus 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.5 0.0 3.5"],
            "unknown object type 'Bus'",
            4,
        ),
        (
            RESULT_ROWS + ["5 9 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.5 0.0 3.5"],
            "beyond the sequence's 2 frames",
            4,
        ),
    ],
)
def test_bad_result_rows_named_by_file_and_line(tmp_path, capsys, rows, message, line):
    data, results = _dataset(tmp_path, rows)
    code, _, err = _eval(capsys, data, results)
    assert code == 2
    assert f"{results / '0000.txt'}:{line}:" in err
    assert message in err


def test_missing_sequence_file_is_named(tmp_path, capsys):
    data, results = _dataset(tmp_path, seqs=("0000", "0001"))
    code, _, err = _eval(capsys, data, results)
    assert code == 2
    assert str(results / "0001.txt") in err and "missing" in err


def test_bad_threshold_is_rejected(tmp_path, capsys):
    data, results = _dataset(tmp_path)
    code, _, err = _eval(capsys, data, results, "--threshold", "1.5")
    assert code == 2 and "(0, 1]" in err
