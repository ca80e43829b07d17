#!/usr/bin/env bash
# Heap allocations per step of a lockstep container run: how much the
# in-process bus and the nodes allocate (on a shared host the count is
# steadier than a wall-clock rate). A malloc counter preloaded into
# `ftc launch SCENARIO --container --mode lockstep --no-record`, run for
# STEPS and for 3 x STEPS steps; the difference over 2 x STEPS steps
# leaves start-up and shutdown out. Counts malloc only (not calloc or
# realloc). Needs gcc (apt-get install gcc).
#
#   scripts/count-mallocs.sh [SCENARIO] [STEPS] [FTC]   (params/paper_tuned.yaml 1000 target/release/ftc)
set -euo pipefail
cd "$(dirname "$0")/.."
scenario=${1:-params/paper_tuned.yaml}
steps=${2:-1000}
ftc=${3:-target/release/ftc}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cat > "$work/count.c" <<'C'
#include <stdatomic.h>
#include <stddef.h>
#include <stdio.h>
static atomic_long n;
extern void *__libc_malloc(size_t);
void *malloc(size_t s) {
  atomic_fetch_add_explicit(&n, 1, memory_order_relaxed);
  return __libc_malloc(s);
}
__attribute__((destructor)) static void report(void) {
  fprintf(stderr, "MALLOCS %ld\n", (long)n);
}
C
gcc -O2 -shared -fPIC -o "$work/count.so" "$work/count.c"
count() {
  LD_PRELOAD="$work/count.so" ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-88} "$ftc" launch "$scenario" \
    --container --mode lockstep --steps "$1" --no-record -q --out "$work/run_$1" 2>&1 >/dev/null |
    awk '/^MALLOCS/ {n = $2} END {print n}'
}
a=$(count "$steps")
b=$(count $((3 * steps)))
echo "$scenario, container, lockstep: $a mallocs for $steps steps, $b for $((3 * steps))"
echo "mallocs per step: $(( (b - a) / (2 * steps) ))"
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'), $(date -u +%FT%TZ)"
