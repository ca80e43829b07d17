#!/usr/bin/env bash
# Lockstep steps/s of one scenario, plain then secure (DDS Security,
# `--secure` with a fresh `ftc keystore`), alternating, PAIRS times, with the
# same binaries (built with `--features ftc_rosnode/security`; the plain runs
# use them without security). Prints each run's steps/s (`steps_per_second`
# of its launch.json: the step loop only, after every node is up); then the
# relay's added latency, plain and secure alternating PAIRS times each
# (`ftc bench-dds --latency-only --secure`, PINGS pings a run); then the
# machine.
#
#   scripts/bench-secure.sh [SCENARIO] [STEPS] [PAIRS] [PINGS]
#   (params/paper.yaml, 2000, 3, 1000; ROS_DOMAIN_ID: 90 unless set;
#   FTC=path/to/ftc for another build than target/release/ftc)
set -euo pipefail
cd "$(dirname "$0")/.."
SCENARIO="${1:-params/paper.yaml}"
STEPS="${2:-2000}"
PAIRS="${3:-3}"
PINGS="${4:-1000}"
FTC="${FTC:-target/release/ftc}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-90}"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
"$FTC" keystore "$SCENARIO" --out "$TMP/ks" > /dev/null
rate() { python3 -c 'import json,sys; print("%.0f" % json.load(open(sys.argv[1]))["steps_per_second"])' "$1"; }
for i in $(seq "$PAIRS"); do
  for which in plain secure; do
    extra=()
    [ "$which" = secure ] && extra=(--secure "$TMP/ks")
    out="$("$FTC" launch "$SCENARIO" --mode lockstep --steps "$STEPS" --no-record -q \
      --out "$TMP/$which-$i" "${extra[@]}" 2>&1)" || {
      kept="$(mktemp -d /tmp/bench-secure-failed.XXXXXX)"
      cp -r "$TMP/$which-$i" "$kept/"
      echo "$which: $out (its run directory, logs included: $kept)" >&2
      exit 1
    }
    echo "$which $(rate "$TMP/$which-$i/launch.json") steps/s"
  done
done
"$FTC" bench-dds --latency-only --secure --scenario "$SCENARIO" --pings "$PINGS" \
  --repeat "$PAIRS" | grep latency
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load average $(cut -d' ' -f1-3 /proc/loadavg)"
