"""`python -m nodes.recorder`: the recorder node's process."""

from pipeline.node_process import run_node_module

run_node_module("nodes.recorder.node")
