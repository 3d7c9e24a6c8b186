"""Which settings dataclass each node type has (`nodes/<type>/settings.py`, `CONFIG`): what the
application checks a launch file's `args` against. The runtime's launcher is handed this, since
the runtime never imports the nodes."""

from __future__ import annotations

import importlib

from pipeline.errors import InputError


def settings_of(node_type: str) -> type:
    try:
        return importlib.import_module(f"nodes.{node_type}.settings").CONFIG
    except ModuleNotFoundError as exc:
        raise InputError(f"node type '{node_type}' has no settings (nodes/{node_type}/settings.py)") from exc
