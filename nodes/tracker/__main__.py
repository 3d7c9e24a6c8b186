"""`python -m nodes.tracker`: the tracker node's process."""

from pipeline.node_process import run_node_module

run_node_module("nodes.tracker.node")
