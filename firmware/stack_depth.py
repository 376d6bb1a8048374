#!/usr/bin/env python3
"""Worst-case stack depth of the core's entry points, from GCC's -fcallgraph-info=su files.

Each .ci file is a VCG graph: a node per function with its own frame ("N bytes
(static)"), an edge per call. The depth of a function is its frame plus the
deepest of its callees; the core has no recursion and no indirect calls, so
this is a bound, not an estimate. Functions outside the core (libm, memcpy)
count as 0 bytes: with -fno-math-errno the M4F computes sqrtf in one
instruction, and memcpy/memset are leaf functions with frames of a few words.
Library functions (libm's sinf, atan2f, ...) are read from the archives given
with --lib: their frames from the prologues (push, vpush, sub sp) and their
calls from the relocations, as arm-none-eabi-objdump -dr shows them.
--unreachable FN drops a function the caller shows is never entered.

usage: stack_depth.py [--limit ENTRY=BYTES ...] [--lib LIB.a ...] [--unreachable FN ...] FILE.ci ...
Prints ENTRY depth and path; exits 1 if an entry exceeds its limit.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys

NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
FRAME = re.compile(r"\\n(\d+) bytes \(([a-z,]+)\)")


UNBOUNDED: set[str] = set()  # functions with a dynamic frame of unknown size (alloca, VLAs)


def load(paths: list[str]) -> tuple[dict[str, int], dict[str, set[str]]]:
    frames: dict[str, int] = {}
    calls: dict[str, set[str]] = {}
    for path in paths:
        text = open(path, encoding="utf-8").read()
        for title, label in NODE.findall(text):
            m = FRAME.search(label)
            if m:
                if "dynamic" in m.group(2) and "bounded" not in m.group(2):
                    UNBOUNDED.add(title)
                frames[title] = int(m.group(1))
        for src, dst in EDGE.findall(text):
            calls.setdefault(src, set()).add(dst)
    return frames, calls


REG_LIST = re.compile(r"\{([^}]*)\}")
RELOC_CALL = re.compile(r"R_ARM_THM_(?:CALL|JUMP24|JUMP19)\s+(\S+)")


def _count_registers(text: str) -> tuple[int, int]:
    """(core registers, bytes) in a register list such as {r4-r7, lr} or {d8-d9}."""
    total = 0
    for part in REG_LIST.search(text).group(1).split(","):  # type: ignore[union-attr]
        part = part.strip()
        size = 8 if part.startswith("d") else 4
        if "-" in part:
            a, b = part.split("-")
            total += size * (int(b[1:]) - int(a[1:]) + 1)
        elif part:
            total += size
    return 0, total


def load_library(path: str, frames: dict[str, int], calls: dict[str, set[str]], objdump: str) -> None:
    out = subprocess.run([objdump, "-dr", "--no-show-raw-insn", path], capture_output=True, text=True, check=True).stdout
    fn = None
    for line in out.splitlines():
        head = re.match(r"^[0-9a-f]+ <([^>]+)>:$", line)
        if head:
            fn = head.group(1)
            if fn not in frames:  # the project's own .ci files win
                frames[fn] = 0
            continue
        if fn is None:
            continue
        reloc = RELOC_CALL.search(line)
        if reloc:
            if reloc.group(1) != fn:
                calls.setdefault(fn, set()).add(reloc.group(1))
            continue
        fields = line.split("\t")
        if len(fields) < 3:
            continue
        op, args = fields[1].strip(), fields[2].strip()
        if op in ("push", "push.w", "vpush") or (op.startswith("stmdb") and args.startswith("sp!")):
            frames[fn] += _count_registers(args)[1]
        elif op in ("sub", "sub.w", "subw") and args.startswith("sp,"):
            imm = re.search(r"#(\d+)", args)
            if imm:
                frames[fn] += int(imm.group(1))


def _reachable(fn: str, calls: dict[str, set[str]]) -> set[str]:
    seen, todo = set(), [fn]
    while todo:
        f = todo.pop()
        if f not in seen:
            seen.add(f)
            todo.extend(calls.get(f, ()))
    return seen


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--limit", action="append", default=[], help="ENTRY=BYTES: fail above")
    p.add_argument("--lib", action="append", default=[], help="a static library whose functions may be called")
    p.add_argument("--unreachable", action="append", default=[], help="a function that is never entered")
    p.add_argument("--objdump", default="arm-none-eabi-objdump")
    p.add_argument("files", nargs="+")
    args = p.parse_args()
    frames, calls = load(args.files)
    for lib in args.lib:
        load_library(lib, frames, calls, args.objdump)
    for fn in args.unreachable:
        frames.pop(fn, None)
        calls.pop(fn, None)
        for callees in calls.values():
            callees.discard(fn)

    memo: dict[str, tuple[int, tuple[str, ...]]] = {}
    visiting: set[str] = set()
    cycles: set[str] = set()

    def depth(fn: str) -> tuple[int, tuple[str, ...]]:
        if fn in memo:
            return memo[fn]
        if fn in visiting:  # recursion: no bound through here
            cycles.add(fn)
            return 0, (f"{fn} (recursion)",)
        visiting.add(fn)
        best: tuple[int, tuple[str, ...]] = (0, ())
        for callee in sorted(calls.get(fn, ())):
            d = depth(callee)
            if d[0] > best[0]:
                best = d
        visiting.discard(fn)
        memo[fn] = (frames.get(fn, 0) + best[0], (fn.split(":")[-1], *best[1]))
        return memo[fn]

    def resolve(entry: str) -> str:
        """A global's node is its name; a static function's is file:name."""
        if entry in frames or entry in calls:
            return entry
        matches = [t for t in frames if t.endswith(":" + entry)]
        if len(matches) != 1:
            sys.exit(f"stack_depth: {entry}: {'not found' if not matches else 'ambiguous: ' + ', '.join(matches)}")
        return matches[0]

    failed = False
    limits = dict(item.split("=") for item in args.limit)
    for entry, limit in limits.items():
        node = resolve(entry)
        total, path = depth(node)
        reach = _reachable(node, calls)
        why = []
        if total > int(limit):
            why.append("TOO DEEP")
        if cycles & reach:
            why.append("no bound: recursion through " + ", ".join(sorted(f.split(":")[-1] for f in cycles & reach)))
        if UNBOUNDED & reach:
            why.append("no bound: dynamic frames in " + ", ".join(sorted(f.split(":")[-1] for f in UNBOUNDED & reach)))
        failed |= bool(why)
        flag = f"  {'; '.join(why)}" if why else ""
        print(f"  {entry}: {total} bytes worst case (limit {limit}){flag}: {' > '.join(path)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
