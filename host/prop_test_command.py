"""``hmodquad prop-test`` and ``hmodquad fly --prop-test``: the firmware's propeller test on every module."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from .boards import BOARDS
from .prop_test import TEST_TIMEOUT_S, ModuleResult, PropTestError, PropTestLink, format_results, run_prop_test
from .structure import StructureSpec

EXIT_MOTOR_FAILED = 1


def add_prop_test_options(p: argparse.ArgumentParser, flag: str) -> None:
    """--ratio and --timeout (prop-test) or --prop-test-ratio and --prop-test-timeout (fly)."""
    p.add_argument(f"--{flag}ratio", type=int, metavar="N",
                   help="PWM ratio (of 65535) to spin each motor at, written to health.propTestPWMRatio for the test and "
                        "restored after (default: the board's; a brushless board's default, 0, spins nothing)")  # fmt: skip
    p.add_argument(f"--{flag}timeout", type=float, metavar="S",
                   help=f"s for each module's test to finish (default {TEST_TIMEOUT_S:g}: it takes 4.1 s on a brushed "
                        "board, 12.1 s on a brushless one)")  # fmt: skip


def add_prop_test_parser(sub: Any) -> None:
    from .cli import _page

    t = sub.add_parser("prop-test", help="spin each motor of each module alone and find one that does not shake its board",
                       **_page("Run the Crazyflie firmware's propeller test (health.startPropTest) on every module, one module "
                               "at a time, on the floor, and judge each motor by its board's accelerometer variance (X + Y, the "
                               "firmware's units) against the firmware's thresholds (health.propTestThresholdL, "
                               "health.propTestThreshold): a stopped motor or a lost propeller does not shake the board. Exit 0 "
                               "every motor passed, 1 a motor failed, 2 the test could not run (one line says why).",
                               "docs/flying.md#the-propeller-test"))  # fmt: skip
    t.add_argument("structure", help="a preset or a YAML structure file (its modules' boards say which are brushed)")
    t.add_argument("--uris", required=True, help="one cflib URI per module, in module order, comma-separated")
    add_prop_test_options(t, "")
    t.add_argument("--connect-timeout", type=float, default=20.0, metavar="S", help="s to wait for each module's link (default 20)")
    t.add_argument("--cache", help="cflib TOC cache folder (default ~/.cache/hmodquad/cflib-toc)")
    t.add_argument("--json", action="store_true", help="print the results as one JSON object")
    t.set_defaults(func=cmd_prop_test)


def check_options(ratio: int | None, timeout_s: float | None, flag: str) -> float:
    """The options checked (one line naming the bad one); returns the timeout to use."""
    from .cli import CliError

    if ratio is not None and not 0 < ratio <= 0xFFFF:
        raise CliError(f"--{flag}ratio must be within 1..65535, got {ratio}")
    if timeout_s is None:
        return TEST_TIMEOUT_S
    if not 0.0 < timeout_s <= 600.0:  # NaN too
        raise CliError(f"--{flag}timeout must be within (0, 600] s, got {timeout_s:g}")
    return timeout_s


def check_motors(link: PropTestLink, spec: StructureSpec, ratio: int | None, timeout_s: float, say: Any) -> list[ModuleResult]:
    """Every module's propeller test; PropTestError (or the transport's ParamError) as a CliError: one line, exit 2."""
    from .cflib_transport import ParamError
    from .cli import CliError

    brushed = [m.params.board is not None and not BOARDS[m.params.board].brushless for m in spec.modules]
    try:
        return run_prop_test(link, [m.name for m in spec.modules], brushed, ratio=ratio, timeout_s=timeout_s, say=say)
    except (PropTestError, ParamError) as e:
        raise CliError(f"propeller test: {e}") from None


def failures(results: list[ModuleResult]) -> str:
    """'module 2 (b) M2, M4; ...', or '' when every motor passed."""
    return "; ".join(f"module {r.module + 1} ({r.name}) " + ", ".join(f"M{m}" for m in r.failed) for r in results if r.failed)


def print_results(results: list[ModuleResult], file: Any = sys.stderr) -> None:
    print("propeller test (X + Y accelerometer variance of each motor spun alone, the firmware's units):", file=file)
    for line in format_results(results):
        print(line, file=file)


def cmd_prop_test(args: argparse.Namespace) -> int:
    from .cflib_transport import DEFAULT_CACHE, CflibTransport, ConnectError
    from .cli import CliError, _StatusLine, resolve_structure

    spec, _source = resolve_structure(args.structure)
    timeout_s = check_options(args.ratio, args.timeout, "")
    uris = [u.strip() for u in args.uris.split(",") if u.strip()]
    if len(uris) != len(spec.modules):
        raise CliError(f"--uris gives {len(uris)} URIs; the structure has {len(spec.modules)} modules (in module order)")
    status = _StatusLine(not args.json)
    try:
        status(f"connecting {len(spec.modules)} modules")
        try:
            transport = CflibTransport(uris, cache_dir=Path(args.cache) if args.cache else DEFAULT_CACHE,
                                       names=[m.name for m in spec.modules], connect_timeout_s=args.connect_timeout,
                                       broadcast=False)  # fmt: skip
        except ConnectError as e:
            raise CliError(str(e)) from e
        try:
            results = check_motors(transport, spec, args.ratio, timeout_s, status)
        finally:
            transport.close()
    finally:
        status.done()
    failed = failures(results)
    if args.json:
        json.dump({"passed": not failed, "modules": [r.to_json() for r in results]}, sys.stdout)
        sys.stdout.write("\n")
    else:
        print_results(results, sys.stdout)
        print(f"{spec.name}: " + (f"FAILED: {failed}" if failed else "every motor passed"))
    return EXIT_MOTOR_FAILED if failed else 0
