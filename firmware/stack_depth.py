#!/usr/bin/env python3
"""Worst-case stack depth of the core's entry points, from GCC's -fcallgraph-info=su files.

Each .ci file is a VCG graph: a node per function with its own frame ("N bytes
(static)"), an edge per call. The depth of a function is its frame plus the
deepest of its callees; the core has no recursion and no indirect calls, so
this is a bound, not an estimate. Functions outside the core (libm, memcpy)
count as 0 bytes: with -fno-math-errno the M4F computes sqrtf in one
instruction, and memcpy/memset are leaf functions with frames of a few words.

usage: stack_depth.py [--limit ENTRY=BYTES ...] FILE.ci ...
Prints ENTRY depth and path; exits 1 if an entry exceeds its limit.
"""

from __future__ import annotations

import argparse
import re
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
    p.add_argument("files", nargs="+")
    args = p.parse_args()
    frames, calls = load(args.files)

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
        ok = total <= int(limit) and not (UNBOUNDED & reach) and not (cycles & reach)
        failed |= not ok
        print(f"  {entry}: {total} bytes worst case (limit {limit}){'' if ok else '  TOO DEEP'}: {' > '.join(path)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
