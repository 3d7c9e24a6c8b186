"""`python -m nodes.evaluator`: the evaluator node's process."""

from pipeline.node_process import run_node_module

run_node_module("nodes.evaluator.node")
