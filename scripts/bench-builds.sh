#!/usr/bin/env bash
# Two builds of `ftc` against each other on one `ftc launch`, alternating,
# in one run: each build's `ftc` is copied alone into a directory of its
# own (so both run every node as `ftc host`, none picks up node binaries
# beside it), then PAIRS rounds of OLD, NEW; each line a run's
# launch.json: steps/s and the CPU of the launch (every process it
# started, `resources.cpu_seconds`: step 0 to the last row in). At the end
# the medians and NEW / OLD.
#
#   scripts/bench-builds.sh OLD_FTC NEW_FTC [PAIRS] [-- LAUNCH_ARGS...]
#   (PAIRS 5; LAUNCH_ARGS: params/paper.yaml --group agent --mode lockstep
#    --steps 3000, the recorder on; ROS_DOMAIN_ID: 91 unless set)
#
# README "Benchmarks", "Builds": OLD target/release/ftc, NEW target/dist/ftc
# (cargo build --profile dist -p ftc_launcher --features ftc_rosnode/security).
set -euo pipefail
OLD="$1"
NEW="$2"
PAIRS="${3:-5}"
shift $(($# < 3 ? $# : 3))
[ "${1:-}" = "--" ] && shift
ARGS=("$@")
[ ${#ARGS[@]} -eq 0 ] && ARGS=(params/paper.yaml --group agent --mode lockstep --steps 3000)
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-91}"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
mkdir -p "$TMP/old" "$TMP/new"
cp "$OLD" "$TMP/old/ftc"
cp "$NEW" "$TMP/new/ftc"
: > "$TMP/rows"
for _ in $(seq "$PAIRS"); do
  for which in old new; do
    rm -rf "$TMP/run"
    "$TMP/$which/ftc" launch "${ARGS[@]}" -q --out "$TMP/run" > "$TMP/log" 2>&1 || {
      echo "$which: ftc launch failed:" >&2
      tail -n 5 "$TMP/log" >&2
      exit 1
    }
    python3 - "$which" "$TMP/run/launch.json" <<'EOF' | tee -a "$TMP/rows"
import json, sys
d = json.load(open(sys.argv[2]))
r = d["resources"]
print(f'{sys.argv[1]} {d["steps_per_second"]:.0f} {r["cpu_seconds"]:.2f} {d["deadline_misses"]}')
EOF
  done
done
python3 - "$TMP/rows" <<'EOF'
import statistics, sys
rows = [l.split() for l in open(sys.argv[1])]
med = {}
for w in ("old", "new"):
    sps = [float(r[1]) for r in rows if r[0] == w]
    cpu = [float(r[2]) for r in rows if r[0] == w]
    med[w] = (statistics.median(sps), statistics.median(cpu))
    print(f"{w}: steps/s median {med[w][0]:.0f} (runs {', '.join(f'{s:.0f}' for s in sps)}), "
          f"CPU median {med[w][1]:.2f} s")
print(f"new / old: steps/s {med['new'][0] / med['old'][0]:.3f}, CPU {med['new'][1] / med['old'][1]:.3f}")
EOF
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load average $(cut -d' ' -f1-3 /proc/loadavg)"
