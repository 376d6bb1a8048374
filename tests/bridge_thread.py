"""A Bridge served from a daemon thread, paced to the wall clock, for tests that talk to it through cflib."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

from hmodquad.sim.bridge import Bridge


@contextmanager
def served(b: Bridge, join_s: float = 10.0) -> Iterator[Bridge]:
    """Serve b until the block ends, then stop its thread (waiting up to join_s) and close it."""
    stop = threading.Event()
    thread = threading.Thread(target=b.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    try:
        yield b
    finally:
        stop.set()
        thread.join(join_s)
        b.close()
