"""Node settings (pipeline/config.py): one frozen dataclass gives a node its options, its
launch-file keys and its defaults; hand-made cases of each conversion."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import pytest

from nodes.ego_motion.settings import EgoMotionNodeConfig
from pipeline import config
from pipeline.config import NodeSettings, nested, setting


@dataclass(frozen=True)
class Inner:
    depth: int = setting(3, "how deep")
    fast: bool = setting(True, "go fast")


@dataclass(frozen=True, kw_only=True)
class Example(NodeSettings):
    name: str = setting("example", "node name")
    data: str = setting(help="a folder")
    rate: float = setting(0.0, "frames per second")
    limit: float | None = setting(None, "optional limit")
    mode: str = setting("a", "the mode", choices=("a", "b"))
    inner: Inner = nested(Inner)


def parse(argv):
    parser = argparse.ArgumentParser()
    config.add_arguments(parser, Example)
    return config.from_namespace(Example, parser.parse_args(argv))


def test_options_come_from_the_fields_with_their_defaults_and_help():
    parser = argparse.ArgumentParser()
    config.add_arguments(parser, Example)
    text = parser.format_help()
    assert "--rate RATE" in text and "frames per second (default: 0.0)" in text
    assert "--depth DEPTH" in text and "--fast, --no-fast" in text  # nested settings are flat options
    c = parse(["--data", "d", "--rate", "2.5", "--limit", "1", "--mode", "b", "--depth", "5", "--no-fast"])
    assert c == Example(data="d", rate=2.5, limit=1.0, mode="b", inner=Inner(depth=5, fast=False))
    assert parse(["--data", "d"]) == Example(data="d")


def test_required_settings_and_choices_are_enforced_by_the_parser():
    with pytest.raises(SystemExit):
        parse([])  # --data is required
    with pytest.raises(SystemExit):
        parse(["--data", "d", "--mode", "c"])


def test_launch_file_args_are_checked_and_converted():
    c = config.from_mapping(Example, {"data": "d", "rate": 10, "depth": 4, "fast": False}, "f.yaml: nodes[0]")
    assert c.rate == 10.0 and isinstance(c.rate, float) and c.inner == Inner(4, False)
    for args, message in [
        (
            {"data": "d", "rat": 1},
            "f.yaml: nodes[0]: unknown key 'rat' (allowed: trace, data, rate, limit, mode, depth, fast)",
        ),
        ({"data": "d", "rate": "fast"}, "f.yaml: nodes[0].rate: must be float, found 'fast'"),
        ({"data": "d", "depth": 2.5}, "f.yaml: nodes[0].depth: must be a whole number, found 2.5"),
        ({"data": "d", "fast": "yes"}, "f.yaml: nodes[0].fast: must be true or false, found 'yes'"),
        ({"data": "d", "mode": "c"}, "f.yaml: nodes[0].mode: must be one of a, b, found 'c'"),
        ({"data": "d", "endpoint": "tcp/x:1"}, "'endpoint' is set by the launcher"),
        ({}, "f.yaml: nodes[0]: missing required key(s) data"),
    ]:
        with pytest.raises(ValueError) as err:
            config.from_mapping(Example, args, "f.yaml: nodes[0]")
        assert str(err.value) == message or message in str(err.value), str(err.value)


def test_changed_settings_round_trip_through_the_command_line():
    c = Example(data="d", rate=2.0, inner=Inner(fast=False))
    changed = config.changed(c)
    assert changed == {
        "data": "d",
        "rate": 2.0,
        "fast": False,
    }  # required + non-default; name/endpoint are the launcher's
    argv = config.to_arguments(changed)
    assert argv == ["--data", "d", "--rate", "2.0", "--no-fast"]
    assert parse(argv) == c


def test_the_kiss_icp_settings_are_options_of_the_ego_motion_node():
    parser = argparse.ArgumentParser()
    config.add_arguments(parser, EgoMotionNodeConfig)
    c = config.from_namespace(
        EgoMotionNodeConfig, parser.parse_args(["--voxel-size", "1.5", "--max-points-per-voxel", "20"])
    )
    assert (c.core.voxel_size, c.core.max_points_per_voxel, c.core.max_range) == (1.5, 20, 100.0)


def test_a_mutable_default_is_refused():
    with pytest.raises(TypeError):
        setting([], "a list")


def test_a_config_that_checks_its_values_is_refused_with_the_key_or_by_the_parser(capsys):
    from nodes.evaluator.settings import EvaluatorNodeConfig
    from pipeline.bus import node_main

    with pytest.raises(ValueError) as err:
        config.from_mapping(EvaluatorNodeConfig, {"metrics_duty": 1.5}, "f.yaml: nodes[2]")
    assert str(err.value) == "f.yaml: nodes[2]: metrics_duty must be in (0, 1] (a share of a core), found 1.5"
    with pytest.raises(SystemExit) as exit_:
        node_main("evaluator", "doc", EvaluatorNodeConfig, lambda c: 0, ["--metrics-duty", "0"])
    assert exit_.value.code == 2 and "metrics_duty must be in (0, 1]" in capsys.readouterr().err
    assert config.from_mapping(EvaluatorNodeConfig, {"metrics_duty": 0.25}, "f").metrics_duty == 0.25
