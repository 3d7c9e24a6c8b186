"""The viewer node's settings: its command-line options and launch-file keys (pipeline/config.py)."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.config import NodeSettings, setting
from pipeline.scene_style import TRAIL_FRAMES


@dataclass(frozen=True, kw_only=True)
class ViewerConfig(NodeSettings):
    name: str = setting("viewer", "node name on the bus")
    port: int = setting(8765, "port of the Foxglove WebSocket (0: any free one, logged)")
    host: str = setting("127.0.0.1", "address the WebSocket listens on")
    inbox: int = setting(64, "bus messages waiting to be converted; more are dropped (counted as 'dropped')")
    client_backlog: int = setting(64, "messages queued per WebSocket client before its oldest are dropped")
    trail_frames: int = setting(TRAIL_FRAMES, "frames of a track's trail")
    wait_for: str = setting(
        "", "comma-separated node names that must be up before the viewer joins the bus", node_list=True
    )
    wait_timeout: float = setting(60.0, "seconds to wait for them")
    until_gone: str = setting(
        "", "comma-separated node names: stop once they were all seen and then all left the bus", node_list=True
    )
    linger: float = setting(2.0, "seconds all of --until-gone must stay away before the viewer stops")
    stop_timeout: float = setting(2.0, "seconds the WebSocket server gets to close its clients when stopping")


CONFIG = ViewerConfig
