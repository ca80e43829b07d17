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
#   (live_client.mjs count); and the decoding client again at nice 19, as
#   a viewer sharing the robot's cores would be run (the graph first);
#   and one decoding client that subscribes only to the topics of the
#   shipped Foxglove layout (docs/foxglove/ftc.json; live_client.mjs
#   layout), what Foxglove itself subscribes to with that layout open.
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
# Needs the release build (cargo build --release --workspace),
# scripts/node-deps.sh and /usr/bin/time.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SCENARIO="${1:-$REPO/params/paper_tuned.yaml}"
STEPS="${2:-2000}"
REPEAT="${3:-3}"
PAIRS="${FTC_BENCH_PAIRS:-record no-record}"
FTC="$REPO/target/release/ftc"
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
  rm -rf "$out" "$TMP/cpu.launch" "$TMP/cpu.client"
  : > "$TMP/cpu.client"
  local T=(/usr/bin/time -f "%U %S")
  local args=("$SCENARIO" --mode lockstep --steps "$STEPS" -q "${EXTRA[@]}" --out "$out")
  [ "$record" = no ] && args+=(--no-record)
  case "$live" in
    off) "${T[@]}" -o "$TMP/cpu.launch" "$FTC" launch "${args[@]}" ;;
    alone) "${T[@]}" -o "$TMP/cpu.launch" "$FTC" launch "${args[@]}" --live "127.0.0.1:$PORT" ;;
    client | counter | niced | layout)
      "${T[@]}" -o "$TMP/cpu.launch" "$FTC" launch "${args[@]}" --live "127.0.0.1:$PORT" --live-wait-clients 1 &
      local launch=$!
      local mode=read
      [ "$live" = counter ] && mode=count
      local layout=()
      [ "$live" = layout ] && mode=layout && layout=("$REPO/docs/foxglove/ftc.json")
      # niced: the decoding client at the lowest priority, as a viewer on
      # the robot's own cores would be run (the graph's processes first).
      local nice=(nice -n 0)
      [ "$live" = niced ] && nice=(nice -n 19)
      (cd "$NODE_DIR" && "${T[@]}" -o "$TMP/cpu.client" "${nice[@]}" node live_client.mjs "$mode" "ws://127.0.0.1:$PORT" "${layout[@]}" > "$TMP/client.json")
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
  [ "$live" = niced ] && note=" (the client, at nice 19, decoded $(decoded) messages)"
  [ "$live" = counter ] && note=" (the client counted $(decoded) messages)"
  [ "$live" = layout ] && note=" (the layout's client decoded $(decoded) messages)"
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
        run record_niced yes niced
        run record_layout yes layout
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
def med(name):
    v = [float(x) for x in open(os.path.join(tmp, name)).read().split()]
    return statistics.median(v), len(v)
if "record" in pairs:
    (off, n), (on, _), (cnt, _), (nic, _), (lay, _) = (
        med("record_off"), med("record_client"), med("record_counter"), med("record_niced"),
        med("record_layout"))
    print(f"with the recorder, lockstep steps/s, median of {n}: without the live view {off:.0f}; "
          f"with it and one client {on:.0f} (ratio {on / off:.3f}); "
          f"with it and one client only counting frames {cnt:.0f} (ratio {cnt / off:.3f}); "
          f"with it and one decoding client at nice 19 {nic:.0f} (ratio {nic / off:.3f}); "
          f"with it and one client decoding the layout's topics {lay:.0f} (ratio {lay / off:.3f})")
def cpu(name):
    return statistics.median(float(x) for x in open(os.path.join(tmp, name + ".cpu")).read().split())
names = [n for n in ("record_off", "record_client", "record_counter", "record_niced",
                     "record_layout")
         if "record" in pairs] + \
    [n for n in ("norecord_off", "norecord_alone", "norecord_client") if "no-record" in pairs]
base = {"record": cpu("record_off") if "record" in pairs else None,
        "norecord": cpu("norecord_off") if "no-record" in pairs else None}
print("CPU ms per step (launch + client, user + sys), median: " + "; ".join(
    f"{n} {cpu(n):.2f} (ratio {cpu(n) / base[n.split('_')[0]]:.3f})" for n in names))
if "no-record" in pairs:
    (off, n), (alone, _), (on, _) = med("norecord_off"), med("norecord_alone"), med("norecord_client")
    print(f"--no-record, lockstep steps/s, median of {n}: without the live view {off:.0f}; "
          f"with it, no client {alone:.0f} (ratio {alone / off:.3f}); "
          f"with it and one client {on:.0f} (ratio {on / off:.3f})")
PY
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
