"""Review s23: Ctrl-C between two modules' gain writes (fly --gain's put-back)."""

from __future__ import annotations

import os
import signal
import time

import pytest
from test_board_gains import Boards

from hmodquad.board_gains import set_board_gains
from hmodquad.sim.overrides import apply_gains


def test_ctrl_c_between_two_modules_writes_puts_the_written_ones_back() -> None:
    """The signal comes as module 2's writes are announced (the status line: `say`), after module 1's last
    write was read back and before module 2's first: outside set_param's try, so module 1 kept the new gains,
    modules 2 and 3 the old ones, and the interrupt said nothing of it."""
    b = Boards(3)

    def say(text: str) -> None:
        if text.startswith("module 2: writing"):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)  # the handler runs at the next bytecode

    with pytest.raises(KeyboardInterrupt) as e:
        set_board_gains(b, 3, {"kiR_x": 400, "kiR_y": 400, "kiR_z": 100}, apply_gains, say)
    held = [rt.gains() for rt in b.rt]
    assert held[0] == held[1] == held[2], [g.kiR for g in held]  # module 1 put back: the modules fly alike
    assert "put back" in str(e.value), str(e.value)
