"""`python -m nodes.ego_motion`: the ego_motion node's process."""

from pipeline.node_process import run_node_module

run_node_module("nodes.ego_motion.node")
