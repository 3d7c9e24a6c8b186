"""`python -m nodes.viewer`: the viewer node's process."""

from pipeline.bus import run_node_module

run_node_module("nodes.viewer.node")
