"""SIGTERM stops a command the way Ctrl-C does.

A process manager (systemd, ``docker stop``, a ROS launch file, ``timeout``)
stops a program with SIGTERM, not SIGINT. Python turns SIGINT into
KeyboardInterrupt, and every clean-stop path here (``hmodquad fly`` lands and
disarms, ``hmodquad bridge`` and ``hmodquad sim`` write their outputs) is an
``except KeyboardInterrupt``. While :func:`sigterm_as_interrupt` is active a
SIGTERM raises :class:`Terminated`, a KeyboardInterrupt, at the same place, so
it takes the same path.

One difference, on purpose: a second Ctrl-C is a person asking for more (in
``fly``: stop waiting for the landing and cut the motors), but a second SIGTERM
is a process manager repeating itself (a launch file sends SIGINT, then SIGTERM
a few seconds later), so only the first SIGTERM raises; later ones are reported
on stderr and the stop already under way finishes. SIGKILL still kills; the
modules then land on their own host timeout.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell's code for Ctrl-C
EXIT_TERMINATED = 128 + signal.SIGTERM  # 143


class Terminated(KeyboardInterrupt):
    """A SIGTERM, raised where Ctrl-C's KeyboardInterrupt would be."""


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, the first SIGTERM raises Terminated in the main thread (elsewhere: no change)."""
    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread may set handlers; a caller in a thread keeps the default
        return
    raised = False

    def handler(signum: int, frame: FrameType | None) -> None:
        nonlocal raised
        if raised:
            print("hmodquad: SIGTERM again: already stopping", file=sys.stderr, flush=True)
            return
        raised = True
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def stopped_by(e: BaseException) -> str:
    """What stopped us, for a person: 'SIGTERM' or 'Ctrl-C'."""
    return "SIGTERM" if isinstance(e, Terminated) else "Ctrl-C"


def exit_code(e: BaseException) -> int:
    """130 for Ctrl-C, 143 for SIGTERM (128 + the signal, as a shell reports it)."""
    return EXIT_TERMINATED if isinstance(e, Terminated) else EXIT_INTERRUPTED
