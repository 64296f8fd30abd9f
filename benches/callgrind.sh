#!/bin/bash
# Instructions per call of a solver function while criterion runs one
# benchmark in --profile-time mode, under callgrind (independent of the
# machine's load; docs/PERFORMANCE.md).
#   benches/callgrind.sh BENCH_BINARY BENCH_REGEX FUNCTION OUT_FILE [SECONDS]
# e.g. benches/callgrind.sh target/release/deps/core-<hash> '^batch_ml_110_samples$' \
#        'rssi_core::batch::estimate_batch' /tmp/cg.out 20
# Every caller's calls are summed: a benchmark's setup calling the same
# function is included (read `callgrind_annotate --tree=caller OUT_FILE` then).
set -euo pipefail
bin=$1; filter=$2; fn=$3; out=$4; secs=${5:-20}
valgrind --tool=callgrind --callgrind-out-file="$out" --toggle-collect="$fn" \
  "$bin" --bench "$filter" --profile-time "$secs" >/dev/null 2>"$out.log"
ir=$(callgrind_annotate --inclusive=yes "$out" | grep "PROGRAM TOTALS" | awk '{gsub(",","",$1); print $1}')
calls=$(callgrind_annotate --tree=caller --inclusive=yes "$out" | grep -B30 "\*  .*${fn}" \
  | grep -oE "\(([0-9]+)x\)" | tr -d '(x)' | paste -sd+ | bc)
echo "$filter $fn instructions=$ir calls=$calls per_call=$((ir / calls))"
