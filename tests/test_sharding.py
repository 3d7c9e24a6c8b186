"""Trackers sharded by stream: replicas of a tracker split a run's streams (a key-expression
chunk list each), streams keep their ids and their tracks are byte-identical to one tracker's
(also with the streams replayed concurrently, --interleave);
the launch file's `replicas` + `shards` and the expansion of a replicated node's name."""

from __future__ import annotations

from dataclasses import replace

import pytest
import yaml

from mot3d.dataset_run import RunOptions, run_dataset, tracks_text
from mot3d.node_settings import settings_of
from mot3d.stream_data import renamed_dataset
from pipeline.errors import InputError
from pipeline.launcher import load_launch_file

TRAIN = ["0003", "0017", "0000", "0002"]


def per_stream_tracks(result) -> dict[str, str]:
    by_stream: dict[str, dict] = {}
    for t in result.collector.tracks():
        by_stream.setdefault(t.header.stream, {})[t.header.frame] = t
    return {stream: tracks_text(frames) for stream, frames in by_stream.items()}


@pytest.mark.pipeline
def test_two_tracker_replicas_on_eight_streams_give_one_trackers_tracks(kitti_root, tmp_path):
    streams = {f"{1000 + i}": TRAIN[i % len(TRAIN)] for i in range(8)}
    data = renamed_dataset(kitti_root, tmp_path / "data", streams)
    names = list(streams)
    single = run_dataset(RunOptions.for_dataset(str(data), names, evaluate=False), echo=False)
    assert single.exit_code == 0
    shards = (",".join(names[0::2]), ",".join(names[1::2]))  # interleaved: each replica gets every train sequence
    options = RunOptions.for_dataset(str(data), names, evaluate=False, tracker_shards=shards)
    options = replace(options, replay=replace(options.replay, interleave=True))  # and the 8 streams concurrent
    sharded = run_dataset(options, echo=False)
    assert sharded.exit_code == 0
    one, two = per_stream_tracks(single), per_stream_tracks(sharded)
    assert sorted(one) == names and sorted(two) == names
    for stream in names:
        assert two[stream] == one[stream], f"stream {stream}: sharded tracks differ"
    assert one["1000"] == one["1004"] and one["1000"] != one["1001"]  # same sequence, same tracks; others differ
    sources = {t.header.stream: t.header.source for t in sharded.collector.tracks()}
    assert {s for s, src in sources.items() if src == "tracker_0"} == set(names[0::2])
    assert {s for s, src in sources.items() if src == "tracker_1"} == set(names[1::2])
    published = {
        h.node: h.published.get("mot3d.tracks", 0) for hs in sharded.collector.final_health().values() for h in hs
    }
    assert published["tracker_0"] > 0 and published["tracker_1"] > 0  # one tracks message per frame of its streams
    assert published["tracker_0"] + published["tracker_1"] == len(single.collector.tracks())


def test_launch_file_replicas_split_the_streams_and_stand_for_their_names(tmp_path):
    path = tmp_path / "launch.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "nodes": [
                    {"name": "evaluator", "node": "evaluator"},
                    {"name": "tracker", "node": "tracker", "replicas": 2, "shards": ["0000,0002", ["0003", "0004"]]},
                    {
                        "name": "detector_replay",
                        "node": "detector_replay",
                        "args": {"data": "x", "wait_for": "tracker,evaluator"},
                    },
                ]
            }
        )
    )
    config = load_launch_file(path, settings_of)
    nodes = {n.name: n for n in config.nodes}
    assert list(nodes) == ["evaluator", "tracker_0", "tracker_1", "detector_replay"]
    assert nodes["tracker_0"].args["streams"] == "0000,0002" and nodes["tracker_1"].args["streams"] == "0003,0004"
    assert nodes["evaluator"].args["tracks_from"] == "tracker_0,tracker_1"  # its default, expanded
    assert nodes["detector_replay"].args["wait_for"] == "tracker_0,tracker_1,evaluator"
    path.write_text(yaml.safe_dump({"nodes": [{"node": "tracker", "replicas": 2, "shards": ["*"]}]}))
    with pytest.raises(InputError, match="'shards' must list the streams of each of the 2 replica"):
        load_launch_file(path, settings_of)
