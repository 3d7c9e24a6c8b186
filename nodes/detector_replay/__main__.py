"""`python -m nodes.detector_replay`: the detector_replay node's process."""

from pipeline.node_process import run_node_module

run_node_module("nodes.detector_replay.node")
