"""Switching a running tracker's detection source (the control plane of the pipeline).

Request: a Zenoh query on `mot/@control/<tracker>` whose payload is JSON
`{"detector": "<source>"}` (optionally `"stream": "<stream>"`, default every stream). The tracker
replies JSON `{"ok": true, "detector": ..., "stream": ... or null, "previous": {stream: {"source": ...,
"last_frame": ...}}}` at once (schemas/README.md section 10), and switches
each stream at the next frame it tracks, using that source's detections of that frame (it keeps
the last frames of every source for this). It then publishes a `mot3d.source_switch` message on
`mot/<stream>/source/<tracker>` before the tracks of that frame — also at a stream's first
frame — so consumers (the evaluator's per-source segments, recordings) know which source every
frame's tracks came from; it arrives before those tracks because both go out in order over the
tracker's one session.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from pipeline import codecs

CONTROL_PREFIX = "mot/@control"


def control_key(node: str) -> str:
    return f"{CONTROL_PREFIX}/{node}"


def source_key(stream: str, tracker: str) -> str:
    return f"mot/{stream}/source/{tracker}"


SourceSwitch = codecs.SourceSwitch  # announced on source_key(stream, tracker)


@dataclass
class SwitchRequest:
    detector: str
    stream: str | None = None  # None: every stream

    @classmethod
    def parse(cls, payload: bytes) -> SwitchRequest:
        """Raises ValueError with a short reason for a malformed request."""
        try:
            obj = json.loads(payload)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"a switch request is JSON: {exc}") from None
        if (
            not isinstance(obj, dict)
            or not isinstance(obj.get("detector"), str)
            or not obj["detector"]
            or "/" in obj["detector"]
        ):
            raise ValueError('a switch request is {"detector": "<source>"} with an optional "stream"')
        stream = obj.get("stream")
        if stream is not None and not isinstance(stream, str):
            raise ValueError('"stream" must be a string')
        unknown = set(obj) - {"detector", "stream"}
        if unknown:
            raise ValueError(f"unknown field(s) {', '.join(sorted(unknown))} in a switch request")
        return cls(obj["detector"], stream)

    def payload(self) -> bytes:
        return json.dumps({"detector": self.detector, **({"stream": self.stream} if self.stream else {})}).encode()


def request_switch(session, tracker: str, detector: str, stream: str | None = None, timeout: float = 5.0) -> dict:
    """Ask the tracker node `tracker` to switch to `detector`; returns its JSON reply.
    Raises TimeoutError when no tracker of that name answered."""
    replies = session.get(control_key(tracker), payload=SwitchRequest(detector, stream).payload(), timeout=timeout)
    for reply in replies:
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
        raise RuntimeError(f"tracker {tracker} refused the switch: {reply.err.payload.to_string()}")
    raise TimeoutError(f"no tracker '{tracker}' answered on {control_key(tracker)} within {timeout:.0f} s")
