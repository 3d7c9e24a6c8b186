"""The body of `python -m nodes.<name>`: import the node and run its `main()`, with nothing but the
standard library imported before the signal handlers are in place. A Ctrl-C or SIGTERM that
arrives while the node is still importing (numpy, numba, zenoh: a second or more on a loaded
machine) then ends it as cleanly as one that arrives later, with the same log line, instead of
a traceback from the middle of an import. It ends with `os._exit` (see `_exit`), and because the
interpreter is never finalised, zenoh's callback threads may keep their Python thread states
(`pipeline.bus.keep_callback_thread_states`)."""

from __future__ import annotations

import importlib
import os
import signal
import sys


class _Terminated(Exception):
    pass


def _terminated(signum, frame) -> None:
    raise _Terminated()


def run_node_module(module: str) -> None:
    signal.signal(signal.SIGTERM, _terminated)
    try:
        main = importlib.import_module(module).main
    except (KeyboardInterrupt, _Terminated) as exc:
        interrupted = isinstance(exc, KeyboardInterrupt)
        print("interrupted (SIGINT) while starting" if interrupted else "stopped (SIGTERM) while starting", flush=True)
        sys.exit(130 if interrupted else 0)
    from pipeline import bus  # imported by the node already

    bus.keep_callback_thread_states()  # safe here: the process ends with _exit, unfinalised
    _exit(main())


def _exit(code: int) -> None:
    """End the process now: the node has left the bus (bus.run_node's `finally`), so nothing is
    left for the interpreter's finalisation, which waits for every non-daemon thread, and waited
    for ever on a zenoh handler thread (the tracker's control queryable, whose hub was gone)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
