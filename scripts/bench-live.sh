#!/usr/bin/env bash
# The live view's cost: lockstep steps/s of a scenario without the live
# view, with it and no client, and with it and one Foxglove client reading
# and decoding every channel (tests/node/live_client.mjs read),
# alternating, in one run; prints the medians, their ratios to the first
# and the machine. No recorder in any.
#
#   scripts/bench-live.sh [SCENARIO] [STEPS] [REPEAT]   (params/paper_tuned.yaml 2000 3)
#   FTC_BENCH_ARGS="--container" scripts/bench-live.sh  (more `ftc launch` arguments for every run)
#
# Needs the release build (cargo build --release --workspace) and
# scripts/node-deps.sh.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SCENARIO="${1:-$REPO/params/paper_tuned.yaml}"
STEPS="${2:-2000}"
REPEAT="${3:-3}"
FTC="$REPO/target/release/ftc"
NODE_DIR="${FTC_NODE_DIR:-$REPO/build/node}"
bash "$REPO/scripts/node-deps.sh" -q
cp "$REPO/tests/node/live_client.mjs" "$NODE_DIR/"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
PORT="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
read -r -a EXTRA <<< "${FTC_BENCH_ARGS:-}"
rate() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["steps_per_second"])' "$1/launch.json"; }
without=()
alone=()
with=()
for i in $(seq "$REPEAT"); do
  "$FTC" launch "$SCENARIO" --mode lockstep --steps "$STEPS" --no-record -q "${EXTRA[@]}" --out "$TMP/off"
  without+=("$(rate "$TMP/off")")
  "$FTC" launch "$SCENARIO" --mode lockstep --steps "$STEPS" --no-record -q "${EXTRA[@]}" --out "$TMP/alone" \
    --live "127.0.0.1:$PORT"
  alone+=("$(rate "$TMP/alone")")
  "$FTC" launch "$SCENARIO" --mode lockstep --steps "$STEPS" --no-record -q "${EXTRA[@]}" --out "$TMP/on" \
    --live "127.0.0.1:$PORT" --live-wait-clients 1 &
  launch=$!
  (cd "$NODE_DIR" && node live_client.mjs read "ws://127.0.0.1:$PORT" > "$TMP/client.json")
  wait "$launch"
  with+=("$(rate "$TMP/on")")
  echo "run $i: without ${without[-1]} steps/s, live view alone ${alone[-1]}, live view and a client ${with[-1]} (the client decoded $(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["total"])' "$TMP/client.json") messages)"
done
python3 - "${without[*]}" "${alone[*]}" "${with[*]}" <<'PY'
import statistics, sys
off, alone, on = ([float(x) for x in a.split()] for a in sys.argv[1:4])
mo, ma, mn = (statistics.median(v) for v in (off, alone, on))
print(f"lockstep steps/s, median of {len(off)}: without the live view {mo:.0f}; "
      f"with it, no client {ma:.0f} (ratio {ma / mo:.3f}); with it and one client {mn:.0f} (ratio {mn / mo:.3f})")
PY
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
