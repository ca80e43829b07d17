#!/usr/bin/env bash
# Two builds of ftc side by side, per step: the whole `ftc launch` process's
# wall and CPU time (user + sys, /usr/bin/time) of a LONG-step run minus a
# SHORT-step run of the same scenario and options, so start-up, shutdown and
# what launch.json's steps_per_second counts around the steps cancel out.
# OLD then NEW, alternating, PAIRS times; each line: build, the difference's
# wall and CPU seconds for LONG - SHORT steps.
#
#   scripts/bench-steps-pair.sh OLD_FTC NEW_FTC [PAIRS] [SHORT] [LONG] [-- LAUNCH_ARGS...]
#   (PAIRS 3, SHORT 5000, LONG 25000, LAUNCH_ARGS: params/paper.yaml --container
#    --mode lockstep --no-record)
set -euo pipefail
OLD="$1"
NEW="$2"
PAIRS="${3:-3}"
SHORT="${4:-5000}"
LONG="${5:-25000}"
shift $(($# < 5 ? $# : 5))
[ "${1:-}" = "--" ] && shift
ARGS=("$@")
[ ${#ARGS[@]} -eq 0 ] && ARGS=(params/paper.yaml --container --mode lockstep --no-record)
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
run() { # BIN STEPS -> "wall cpu"
  ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}" /usr/bin/time -o "$out/t" -f "%e %U %S" \
    "$1" launch "${ARGS[@]}" --steps "$2" -q --out "$out/run" >/dev/null 2>&1
  awk '{print $1, $2 + $3}' "$out/t"
}
for _ in $(seq "$PAIRS"); do
  for which in old new; do
    bin="$OLD"
    [ "$which" = new ] && bin="$NEW"
    read -r ws cs < <(run "$bin" "$SHORT")
    read -r wl cl < <(run "$bin" "$LONG")
    awk -v w="$which" -v n=$((LONG - SHORT)) -v ws="$ws" -v cs="$cs" -v wl="$wl" -v cl="$cl" \
      'BEGIN { printf "%s %d steps: wall %.2f s cpu %.2f s (runs: %s / %s s)\n", w, n, wl - ws, cl - cs, ws, wl }'
  done
done
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load average $(cut -d' ' -f1-3 /proc/loadavg)"
