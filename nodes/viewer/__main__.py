"""`python -m nodes.viewer`: the viewer node's process."""

from pipeline.node_process import run_node_module

run_node_module("nodes.viewer.node")
