"""The tracker's state of one stream as bytes, so that a restarted tracker continues it exactly.

After every frame it tracks (and when a stream ends) the tracker node publishes the snapshot of
that stream on `mot/@state/<tracker>/<stream>` (pipeline/state_store.py keeps the last one on
the hub). A tracker the launcher restarted fetches its snapshots before it subscribes, restores
each stream, and takes the frames after the snapshot's from the replay's cache (the bus's
history): the same ids, the same filters, so the same tracks as without the restart.

Format (msgpack map, version FORMAT): the stream's bookkeeping (last frame tracked, frames
tracked, active source, ended), the ego-pose chain, and per category the core's `Tracker.state()`
(tracks as the raw bytes of its record array, covariances, extras, last pose) with the shared next id.
Arrays are little-endian float64 bytes with a shape; the track records are read back with the
restoring tracker's own record type, so a snapshot is only restored by a tracker of the same
categories, mode and extras (checked: else `SnapshotError`, and the stream starts afresh).
Private to the tracker: no other node reads it, so it is not part of schemas/.
"""

from __future__ import annotations

import msgpack
import numpy as np

from nodes.tracker.core import StreamTracker, TrackerConfig
from nodes.tracker.ego import EgoPoseChain

FORMAT = 2  # 2: the tracks' extras beside their records


class SnapshotError(ValueError):
    """A snapshot this tracker cannot restore (other format, categories, mode, or damaged)."""


def _array(value) -> dict | None:
    if value is None:
        return None
    arr = np.ascontiguousarray(value, dtype="<f8")
    return {"shape": list(arr.shape), "data": arr.tobytes()}


def _from_array(obj) -> np.ndarray | None:
    if obj is None:
        return None
    return np.frombuffer(obj["data"], dtype="<f8").reshape(obj["shape"]).copy()


def encode(state, configs: list[TrackerConfig], extra_dim: int) -> bytes:
    """The snapshot of a `nodes.tracker.node.TrackedStream`."""
    chain = state.ego_chain
    tracker = None
    if state.tracker is not None:
        tracker = {
            "next_id": state.tracker.ids.next_id,
            "categories": {
                category: {
                    "frame_count": t["frame_count"],
                    "rows": len(t["tracks"]),
                    "tracks": t["tracks"].tobytes(),
                    "P": _array(t["P"]),
                    "extras": _array(t["extras"]),
                    "last_pose": _array(t["last_pose"]),
                    "body_from_ego": _array(t["body_from_ego"]),
                    "ego_from_body": _array(t["ego_from_body"]),
                }
                for category, t in ((c, tr.state()) for c, tr in state.tracker.trackers.items())
            },
        }
    obj = {
        "format": FORMAT,
        "identity": _identity(configs, extra_dim),
        "stream": state.name,
        "last_tracked": state.last_tracked,
        "frames_tracked": state.frames_tracked,
        "ended": state.ended,
        "source": state.source,
        "announce_previous": state.announce_previous,
        "poses_reliable": state.poses_reliable,
        "ego_chain": {
            "chained": _array(chain.chained),
            "measured": _array(chain.measured),
            "velocity": _array(chain.velocity),
            "previous_reliable": chain.previous_reliable,
            "unreliable_frames": chain.unreliable_frames,
        },
        "tracker": tracker,
    }
    return msgpack.packb(obj, use_bin_type=True)


def decode(payload: bytes, configs: list[TrackerConfig], extra_dim: int) -> dict:
    """The fields of a TrackedStream (with its StreamTracker and EgoPoseChain rebuilt) from a
    snapshot; raises SnapshotError when this tracker cannot continue it."""
    try:
        obj = msgpack.unpackb(payload, raw=False)
        if not isinstance(obj, dict) or obj.get("format") != FORMAT:
            raise SnapshotError(f"not a snapshot of format {FORMAT}")
        if obj["identity"] != _identity(configs, extra_dim):
            raise SnapshotError(f"made by a tracker of other settings ({obj['identity']})")
        chain = EgoPoseChain()
        e = obj["ego_chain"]
        chain.chained, chain.measured = _from_array(e["chained"]), _from_array(e["measured"])
        chain.velocity = _from_array(e["velocity"])
        chain.previous_reliable, chain.unreliable_frames = bool(e["previous_reliable"]), int(e["unreliable_frames"])
        tracker = None
        if obj["tracker"] is not None:
            tracker = StreamTracker(configs, extra_dim=extra_dim, first_id=int(obj["tracker"]["next_id"]))
            for category, t in obj["tracker"]["categories"].items():
                core = tracker.trackers[category]
                tracks = np.frombuffer(t["tracks"], dtype=core.tracks.dtype)
                if len(tracks) != t["rows"]:
                    raise SnapshotError(f"category {category}: {len(tracks)} track records, {t['rows']} announced")
                core.restore(
                    {
                        "frame_count": t["frame_count"],
                        "tracks": tracks,
                        "P": _from_array(t["P"]),
                        "extras": _from_array(t["extras"]),
                        "last_pose": _from_array(t["last_pose"]),
                        "body_from_ego": _from_array(t["body_from_ego"]),
                        "ego_from_body": _from_array(t.get("ego_from_body")),
                    }
                )
        return {
            "name": obj["stream"],
            "tracker": tracker,
            "last_tracked": int(obj["last_tracked"]),
            "frames_tracked": int(obj["frames_tracked"]),
            "ended": bool(obj["ended"]),
            "source": obj["source"],
            "announce_previous": obj["announce_previous"],
            "poses_reliable": bool(obj["poses_reliable"]),
            "ego_chain": chain,
        }
    except SnapshotError:
        raise
    except Exception as exc:  # a damaged snapshot: msgpack, keys, shapes
        raise SnapshotError(f"unreadable ({type(exc).__name__}: {exc})") from None


def _identity(configs: list[TrackerConfig], extra_dim: int) -> list:
    return [[c.category for c in configs], sorted({c.mode for c in configs}), extra_dim]
