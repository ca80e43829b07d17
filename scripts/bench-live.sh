#!/usr/bin/env bash
# The live view's cost: lockstep steps/s of a scenario with and without
# the live view, alternating, in one run; prints the medians, their ratios
# and the machine. Two pairs of configurations:
#
#   with the recorder (what `ftc launch --out DIR` runs by default; the
#   live view is then hosted in the recorder's process and forwards what
#   the recorder reads): without the live view; with it and one Foxglove
#   client reading and decoding every channel (tests/node/live_client.mjs
#   read); and, to tell the server's cost from the client's, with one
#   client that subscribes to every channel and only counts the frames
#   (live_client.mjs count); and the decoding client again at idle
#   priority (SCHED_IDLE, `chrt --idle 0`: it runs only when no task of
#   the graph wants the CPU), as a viewer sharing the robot's cores
#   should be run; and one decoding client that subscribes only to the
#   topics of the shipped Foxglove layout (docs/foxglove/ftc.json;
#   live_client.mjs layout), what Foxglove itself subscribes to with that
#   layout open, at normal and at idle priority.
#   --no-record (the live view reads for itself, a reader per topic a
#   client reads): without the live view; with it and no client; with it
#   and one client reading every channel.
#
#   scripts/bench-live.sh [SCENARIO] [STEPS] [REPEAT]   (params/paper_tuned.yaml 2000 3)
#   FTC_BENCH_ARGS="--container" scripts/bench-live.sh  (more `ftc launch` arguments for every run)
#   FTC_BENCH_PAIRS="record" (or "no-record") scripts/bench-live.sh  (one pair only)
#
# Beside steps/s (wall clock, noisy on a shared host), each run's CPU
# time per step: the launch's (every node process it started) plus the
# client's, user + sys (GNU time), so the cost is also seen where other
# work on the host moves the wall-clock rates.
#
# FTC=path/to/ftc: another build (default target/release/ftc; e.g.
# target/dist/ftc, README "Builds").
#
# Needs the release build (cargo build --release --workspace),
# scripts/node-deps.sh and /usr/bin/time.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SCENARIO="${1:-$REPO/params/paper_tuned.yaml}"
STEPS="${2:-2000}"
REPEAT="${3:-3}"
PAIRS="${FTC_BENCH_PAIRS:-record no-record}"
FTC="${FTC:-$REPO/target/release/ftc}"
NODE_DIR="${FTC_NODE_DIR:-$REPO/build/node}"
bash "$REPO/scripts/node-deps.sh" -q
cp "$REPO/tests/node/live_client.mjs" "$NODE_DIR/"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
PORT="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
read -r -a EXTRA <<< "${FTC_BENCH_ARGS:-}"
rate() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["steps_per_second"])' "$1/launch.json"; }
cpu() { awk '{ s += $1 + $2 } END { printf "%.3f", s }' "$@"; }
decoded() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["total"])' "$TMP/client.json"; }

# One run: NAME RECORD(yes|no) LIVE(off|alone|client); appends its rate to $TMP/NAME.
run() {
  local name="$1" record="$2" live="$3" out="$TMP/run"
  rm -rf "$out" "$TMP/cpu.launch" "$TMP/cpu.client" "$TMP/client.json"
  : > "$TMP/cpu.client"
  local T=(/usr/bin/time -f "%U %S")
  local args=("$SCENARIO" --mode lockstep --steps "$STEPS" -q "${EXTRA[@]}" --out "$out")
  [ "$record" = no ] && args+=(--no-record)
  case "$live" in
    off) "${T[@]}" -o "$TMP/cpu.launch" "$FTC" launch "${args[@]}" ;;
    alone) "${T[@]}" -o "$TMP/cpu.launch" "$FTC" launch "${args[@]}" --live "127.0.0.1:$PORT" ;;
    client | counter | idle | layout | layout_idle)
      "${T[@]}" -o "$TMP/cpu.launch" "$FTC" launch "${args[@]}" --live "127.0.0.1:$PORT" --live-wait-clients 1 &
      local launch=$!
      local mode=read
      [ "$live" = counter ] && mode=count
      local layout=()
      case "$live" in layout | layout_idle) mode=layout && layout=("$REPO/docs/foxglove/ftc.json") ;; esac
      # idle, layout_idle: the client at idle priority (SCHED_IDLE), as a
      # viewer on the robot's own cores should be run: any task of the
      # graph that wakes takes the CPU from it at once. (nice 19 does
      # not do that: under the kernel's EEVDF scheduler a waking task
      # does not preempt a niced one before its slice is used, and the
      # decoding client at nice 19 still took about 1 s of CPU per run
      # from the graph, README "Live view: Foxglove".)
      local prio=(chrt --other 0)
      case "$live" in idle | layout_idle) prio=(chrt --idle 0) ;; esac
      (cd "$NODE_DIR" && "${T[@]}" -o "$TMP/cpu.client" "${prio[@]}" node live_client.mjs "$mode" "ws://127.0.0.1:$PORT" "${layout[@]}" > "$TMP/client.json")
      wait "$launch"
      ;;
  esac
  local r
  r="$(rate "$out")"
  echo "$r" >> "$TMP/$name"
  local c
  c="$(cpu "$TMP/cpu.launch" "$TMP/cpu.client")"
  python3 -c 'import sys; print(1000 * float(sys.argv[1]) / int(sys.argv[2]))' "$c" "$STEPS" >> "$TMP/$name.cpu"
  local note=""
  [ "$live" = client ] && note=" (the client decoded $(decoded) messages)"
  [ "$live" = idle ] && note=" (the client, at idle priority, decoded $(decoded) messages)"
  [ "$live" = layout_idle ] && note=" (the layout's client, at idle priority, decoded $(decoded) messages)"
  [ "$live" = counter ] && note=" (the client counted $(decoded) messages)"
  [ "$live" = layout ] && note=" (the layout's client decoded $(decoded) messages)"
  [ -s "$TMP/client.json" ] && decoded >> "$TMP/$name.decoded"
  printf '  %-22s %8.1f steps/s, CPU %6.2f s (launch %s s, client %s s)%s\n' "$name" "$r" "$c" \
    "$(cpu "$TMP/cpu.launch")" "$(cpu "$TMP/cpu.client")" "$note"
}

for i in $(seq "$REPEAT"); do
  echo "round $i"
  for p in $PAIRS; do
    case "$p" in
      record)
        run record_off yes off
        run record_client yes client
        run record_counter yes counter
        run record_idle yes idle
        run record_layout yes layout
        run record_layout_idle yes layout_idle
        ;;
      no-record)
        run norecord_off no off
        run norecord_alone no alone
        run norecord_client no client
        ;;
      *) echo "FTC_BENCH_PAIRS: '$p' is neither record nor no-record" >&2; exit 2 ;;
    esac
  done
done
python3 - "$TMP" "$PAIRS" <<'PY'
import os, statistics, sys
tmp, pairs = sys.argv[1], sys.argv[2].split()
def vals(name, ext=""):
    path = os.path.join(tmp, name + ext)
    return [float(x) for x in open(path).read().split()] if os.path.exists(path) else []
# Per pair: its baseline, then each configuration and what it is.
CONFIGS = {
    "record": ("with the recorder", "record_off", [
        ("record_off", "without the live view"),
        ("record_client", "live view + a client decoding every channel"),
        ("record_counter", "live view + a client counting every frame"),
        ("record_idle", "live view + a client decoding every channel, at idle priority"),
        ("record_layout", "live view + a client decoding the layout's topics"),
        ("record_layout_idle", "live view + a client decoding the layout's topics, at idle priority"),
    ]),
    "no-record": ("--no-record", "norecord_off", [
        ("norecord_off", "without the live view"),
        ("norecord_alone", "live view, no client"),
        ("norecord_client", "live view + a client decoding every channel"),
    ]),
}
for p in pairs:
    title, base, rows = CONFIGS[p]
    b, bc = vals(base), vals(base, ".cpu")
    print(f"{title}, lockstep, {len(b)} rounds; steps/s median, and the median of each round's "
          f"ratio to that round's run without the live view; CPU ms per step (launch + client):")
    for name, what in rows:
        r, c, d = vals(name), vals(name, ".cpu"), vals(name, ".decoded")
        ratios = [x / y for x, y in zip(r, b)]
        cr = [x / y for x, y in zip(c, bc)]
        got = f"; the client got {min(d):.0f}-{max(d):.0f} messages" if d else ""
        print(f"  {what}: {statistics.median(r):.0f} steps/s, ratio {statistics.median(ratios):.3f} "
              f"(rounds {min(ratios):.3f}-{max(ratios):.3f}); CPU {statistics.median(c):.2f} ms/step, "
              f"ratio {statistics.median(cr):.3f}{got}")
PY
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
