"""Several hosts: the three-host pipeline in network namespaces with mutual TLS and the generated
access control (root; `mot3d bench hosts`' checks), and, on loopback addresses (no root), a
tracker whose detections the access control withholds saying so in its health."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml

from mot3d.benchmarks.hosts import run_hosts
from mot3d.certs import make_certificates
from mot3d.netns import have_root, list_namespaces
from pipeline import bus

REPO = __import__("pathlib").Path(__file__).resolve().parents[1]


@pytest.mark.pipeline
@pytest.mark.timeout(300)
def test_three_hosts_with_mutual_tls_and_access_control_equal_one_host(kitti_root, tmp_path):
    usable, why = have_root()
    if not usable:
        pytest.skip(f"the three-host test {why}")
    before = set(list_namespaces())
    result = run_hosts(str(kitti_root), ["0003", "0017"], tmp_path / "out", rate=60.0, lease=2.0, echo=None)
    lines = "\n".join(c.line() for c in result.checks)
    assert [c.name for c in result.checks] == [
        "single-host mot3d run",
        "client without a certificate",
        "three-host launch",
        "tracks equal the single-host run",
        "final metrics equal the single-host run",
        "equal offline mot3d track / mot3d eval",
        "tracker certificate cannot inject detections",
        "the monitor sees health across hosts through the access control",
        "frozen host shown dead within the lease",
        "the run's summary names the lost host",
    ], lines
    assert result.ok, lines
    assert 0 < result.timings["dead_after_s"] <= 3.0
    assert set(list_namespaces()) == before  # every namespace it made is gone


@pytest.mark.pipeline
@pytest.mark.timeout(120)
def test_a_tracker_denied_its_detections_says_so_in_its_health(kitti_root, tmp_path):
    """Two hosts on loopback addresses; the tracker's access omits the detections, so its router
    never lets its subscription through: zenoh drops them silently, the tracker's health tells."""
    port = int(bus.free_endpoint().rsplit(":", 1)[1])
    launch = {
        "hosts": {"sensor": "127.0.0.1", "compute": "127.0.0.2"},
        "port": port,
        "lease_s": 2,
        "security": {"certs": str(tmp_path / "certs")},
        "nodes": [
            {
                "name": "tracker",
                "node": "tracker",
                "host": "compute",
                "args": {"input_timeout": 1.0},
                "access": {
                    "publishes": ["mot/*/tracks", "mot/*/eos/tracker", "mot/*/source/tracker", "mot/@health/tracker"],
                    "subscribes": ["mot/*/eos/detector_replay", "mot/@health/detector_replay"],
                    "queryables": ["mot/@control/tracker"],
                    "queries": ["mot/@flush/tracker"],
                    "latest": ["mot/@health/tracker"],
                    "liveliness": ["mot/@alive/tracker"],
                    "watches": ["mot/@alive/*"],
                },
            },
            {
                "name": "detector_replay",
                "node": "detector_replay",
                "host": "sensor",
                "max_restarts": 0,
                "args": {"data": str(kitti_root), "seqs": "0017", "rate": 30, "wait_for": "tracker"},
            },
        ],
    }
    path = tmp_path / "launch.yaml"
    path.write_text(yaml.safe_dump(launch))
    make_certificates(tmp_path / "certs", launch["hosts"], ["tracker", "detector_replay", "monitor"])
    cli = [sys.executable, "-m", "mot3d.cli", "launch", str(path), "--host"]
    compute = subprocess.Popen(
        [*cli, "compute", "--out", str(tmp_path / "out")],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    sensor = subprocess.Popen([*cli, "sensor"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        sensor_out, _ = sensor.communicate(timeout=90)
        compute_out, _ = compute.communicate(timeout=30)
    finally:
        for p in (sensor, compute):
            if p.poll() is None:
                p.kill()
    assert sensor.returncode == 0 and compute.returncode == 0, sensor_out + compute_out
    assert "no mot3d.detections received although detector_replay published" in compute_out, compute_out
    assert "stream 0017: 145 of its 145 frames were never received" in compute_out
    (tracker,) = [h for h in json.loads((tmp_path / "out" / "health.json").read_text()) if h["node"] == "tracker"]
    assert tracker["extra"]["input_missing_s"] >= 1.0 and tracker["received"].get("mot3d.detections", 0) == 0
