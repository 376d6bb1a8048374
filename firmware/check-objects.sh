#!/usr/bin/env bash
# Fails if any core object compiled for the Cortex-M4 calls a double-precision
# helper (the M4F's FPU is single precision: those run in software) or the
# heap; prints the objects' text/data/bss sizes.
set -euo pipefail
nm=arm-none-eabi-nm
bad=0
for obj in "$@"; do
  undefined=$($nm -u "$obj" | awk '{print $NF}')
  doubles=$(grep -E '^__aeabi_(d[a-z0-9]+|f2d|[iul]2d|l?ui?2d)$' <<<"$undefined" || true)
  heap=$(grep -E '^(_?malloc|_?free|_?calloc|_?realloc|_sbrk|_malloc_r|_free_r)$' <<<"$undefined" || true)
  if [ -n "$doubles" ]; then echo "error: $obj uses double precision: $(echo $doubles)"; bad=1; fi
  if [ -n "$heap" ]; then echo "error: $obj uses the heap: $(echo $heap)"; bad=1; fi
done
arm-none-eabi-size -t "$@"
# -fstack-usage leaves a .su file beside each object: the deepest frames, in bytes
su=$(for obj in "$@"; do if [ -f "${obj%.o}.su" ]; then cat "${obj%.o}.su"; fi; done)
if [ -n "$su" ]; then
  echo "largest stack frames (bytes, per function, not including callees):"
  # awk reads all of sort's output (no early close: head would SIGPIPE sort under pipefail)
  sort -t$'\t' -k2 -n -r <<<"$su" | awk -F'\t' 'NR <= 5 {printf "  %6s  %s\n", $2, $1}'
fi
if [ "$bad" != 0 ]; then exit 1; fi
echo "firmware-check: $# objects, no double-precision helpers, no heap"
