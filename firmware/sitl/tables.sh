#!/bin/sh
# tables.sh OBJECT: the firmware's link-time tables (params, logs, deck drivers and backends, event
# triggers) are arrays placed in named sections and walked by the firmware as one array from a start
# symbol to a stop symbol. GCC on x86 aligns every array of 32 bytes or more to 32, which would leave holes
# between two groups whose size is not a multiple of 32 (a struct log_s is 12 bytes): the
# sections get back the alignment of their elements (4 on 32-bit x86, as on the M4), so the tables stay
# contiguous as on the board.
set -e
secs=$(objdump -h "$1" | awk '$2 ~ /^\.(param|log|deckDriver|deckBackend|eventtrigger)(\.|$)/ { print $2 }')
[ -z "$secs" ] && exit 0
args=""
for s in $secs; do args="$args --set-section-alignment $s=4"; done
# shellcheck disable=SC2086
objcopy $args "$1"
