#!/usr/bin/env bash
# Two builds of ftc side by side: `ftc bench` (--repeat 5) of OLD then NEW,
# alternating, PAIRS times; prints each run's median and best agent-steps/s.
# A build of another commit: `git worktree add /tmp/old REV && cargo build
# --release -p ftc_launcher --manifest-path /tmp/old/Cargo.toml`.
#
#   scripts/bench-pair.sh OLD_FTC NEW_FTC [PAIRS]   (PAIRS: 5)
set -euo pipefail
OLD="$1"
NEW="$2"
PAIRS="${3:-5}"
for _ in $(seq "$PAIRS"); do
  for which in old new; do
    bin="$OLD"
    [ "$which" = new ] && bin="$NEW"
    out="$("$bin" bench --repeat 5 2>&1)"
    median="$(echo "$out" | awk '/^agent-steps\/s/ {print $2}')"
    best="$(echo "$out" | sed -n 's/.*best: \([0-9.e+]*\).*/\1/p')"
    echo "$which median $median best $best"
  done
done
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
