"""The local Dask workers of ``hmodquad sweep`` and Ctrl-C.

Ctrl-C in a terminal reaches the whole process group: the workers ignore it, so the client alone
stops the campaign (cancelling what is left, closing the cluster) and no worker prints a traceback.
Two parts: a worker process starts with SIGINT ignored (``ctrl_c_reaches_only_the_client``: it is
started through a two-line shell wrapper that ignores it and execs Python, which then keeps it ignored),
so a Ctrl-C during its second of imports does not interrupt them; and ``dask_setup`` (a Dask preload)
ignores it again in a worker started otherwise.
"""

from __future__ import annotations

import multiprocessing.spawn
import os
import shlex
import signal
import sys
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


@contextmanager
def ctrl_c_reaches_only_the_client() -> Iterator[None]:
    """While inside, the processes multiprocessing spawns (Dask's local workers, also those restarted
    later) start with SIGINT ignored. A process started with a signal ignored keeps it so through exec,
    and Python then installs no KeyboardInterrupt handler. multiprocessing's executable is the process's
    one setting, put back on leaving."""
    if sys.platform == "win32":
        yield
        return
    before = multiprocessing.spawn.get_executable()
    with tempfile.TemporaryDirectory(prefix="hmodquad-sweep-") as folder:
        wrapper = Path(folder) / "python"
        wrapper.write_text(f"#!/bin/sh\ntrap '' INT\nexec {shlex.quote(sys.executable)} \"$@\"\n")
        wrapper.chmod(0o700)
        if not os.access(wrapper, os.X_OK):  # a temporary folder mounted noexec: the preload alone, as before
            yield
            return
        multiprocessing.spawn.set_executable(os.fsdecode(wrapper))
        try:
            yield
        finally:
            multiprocessing.spawn.set_executable(before)


def dask_setup(worker: Any) -> None:
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
