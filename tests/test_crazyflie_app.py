"""The Crazyflie app's glue: what it declares matches what the bridge serves, and it builds in the core."""

from __future__ import annotations

import re
from pathlib import Path

from hmodquad.sim.module_vars import LOGS, PARAMS

ROOT = Path(__file__).resolve().parents[1]
APP = ROOT / "firmware" / "crazyflie" / "src" / "hmq_app.c"
PARAM_CTYPES = {"PARAM_FLOAT": "float", "PARAM_UINT32": "uint32_t", "PARAM_UINT8": "uint8_t", "PARAM_INT8": "int8_t"}
LOG_CTYPES = {"LOG_FLOAT": "float", "LOG_UINT32": "uint32_t", "LOG_UINT8": "uint8_t", "LOG_INT8": "int8_t"}


def _declared(kind: str) -> list[tuple[str, str, str, bool]]:
    """(group, name, ctype, read_only) in the order the app declares them."""
    out, group = [], None
    for line in APP.read_text().splitlines():
        if m := re.match(rf"{kind}_GROUP_START\((\w+)\)", line):
            group = m.group(1)
        elif re.match(rf"{kind}_GROUP_STOP", line):
            group = None
        elif m := re.match(rf"{kind}_ADD(?:_WITH_CALLBACK)?\(([A-Z0-9_ |]+), (\w+),", line):
            assert group is not None, line
            flags = [f.strip() for f in m.group(1).split("|")]
            table = PARAM_CTYPES if kind == "PARAM" else LOG_CTYPES
            out.append((group, m.group(2), table[flags[0]], "PARAM_RONLY" in flags))
    return out


def test_the_app_declares_the_bridges_parameters() -> None:
    expected = [(p.group, p.name, p.ctype, p.write is None) for p in PARAMS]
    assert _declared("PARAM") == expected


def test_the_app_declares_the_bridges_log_variables() -> None:
    expected = [(v.group, v.name, v.ctype, False) for v in LOGS]
    assert _declared("LOG") == expected


def test_the_apps_kbuild_builds_every_core_source_the_board_needs() -> None:
    core = ROOT / "firmware" / "core"
    listed = set(re.findall(r"obj-y \+= (\w+)\.o", (core / "Kbuild").read_text()))
    host_only = {"hmq_abi", "hmq_presets"}  # the ctypes size check and the host's presets
    assert listed == {p.stem for p in core.glob("*.c")} - host_only
    link = ROOT / "firmware" / "crazyflie" / "core"
    assert link.is_symlink() and link.resolve() == core.resolve()


def test_the_bridges_boards_that_arm_themselves_give_the_runtime_the_apps_re_arm_grace() -> None:
    """sim/board.py's REARM_GRACE_US is what hmq_app.c gives the runtime on a board built without
    CONFIG_MOTORS_REQUIRE_ARMING: HMQ_REARM_GRACE_CRAZYFLIE_US, within the core's bound."""
    from hmodquad.sim.board import LANDED_REARM_MS, PREFLIGHT_REARM_MS, REARM_GRACE_US

    header = (ROOT / "firmware" / "core" / "hmq_module.h").read_text()
    value = {m.group(1): int(m.group(2)) for m in re.finditer(r"#define (HMQ_REARM_GRACE_\w+) (\d+)u", header)}
    assert value["HMQ_REARM_GRACE_CRAZYFLIE_US"] == REARM_GRACE_US <= value["HMQ_REARM_GRACE_MAX_US"]
    assert REARM_GRACE_US > 1000 * max(PREFLIGHT_REARM_MS, LANDED_REARM_MS)  # every re-arm fits in it
    app = APP.read_text()
    assert re.search(r"#ifndef CONFIG_MOTORS_REQUIRE_ARMING[^\n]*\n\s*hmq_module_set_rearm_grace\(&module, "
                     r"HMQ_REARM_GRACE_CRAZYFLIE_US\);\n#endif", app)  # fmt: skip
