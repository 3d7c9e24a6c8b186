"""`python -m nodes.recorder`: the recorder node's process."""

from pipeline.bus import run_node_module

run_node_module("nodes.recorder.node")
