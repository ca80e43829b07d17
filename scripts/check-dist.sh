#!/usr/bin/env bash
# The `dist` build (root Cargo.toml: fat LTO, one codegen unit; README
# "Benchmarks", "Builds"), which the graph benchmarks use: builds its `ftc`
# and checks that a lockstep run of it over DDS (every node as `ftc host`,
# a process per agent, the recorder on) equals the release build's
# `ftc sim` byte for byte, trajectory.csv and summary.json. scripts/test.sh
# runs it after the release build.
#
#   scripts/check-dist.sh [SCENARIO] [STEPS]   (params/paper_tuned.yaml 400)
set -euo pipefail
cd "$(dirname "$0")/.."
SCENARIO="${1:-params/paper_tuned.yaml}"
STEPS="${2:-400}"
cargo build --profile dist -p ftc_launcher --features ftc_rosnode/security
[ -x target/release/ftc ] || cargo build --release -p ftc_launcher --features ftc_rosnode/security
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
# A ROS_DOMAIN_ID no DDS test holds: the tests' lock files (tests/src/lib.rs,
# `domain()`: flock on /tmp/ftc-mas-domain-ID.lock, ids 1..=101).
LOCKS="${FTC_TEST_LOCK_DIR:-/tmp}"
domain=""
for id in $(seq 101 -1 1); do
  exec 9> "$LOCKS/ftc-mas-domain-$id.lock"
  if flock -n 9; then
    domain="$id"
    break
  fi
  exec 9>&-
done
[ -n "$domain" ] || { echo "check-dist: no free ROS_DOMAIN_ID in 1..101" >&2; exit 1; }
mkdir -p "$TMP/dist"
cp target/dist/ftc "$TMP/dist/ftc"
ROS_DOMAIN_ID="$domain" "$TMP/dist/ftc" launch "$SCENARIO" --mode lockstep --group agent \
  --steps "$STEPS" -q --out "$TMP/dds" > "$TMP/launch.log" 2>&1 || {
  echo "check-dist: the dist build's lockstep launch failed:" >&2
  tail -n 20 "$TMP/launch.log" >&2
  exit 1
}
target/release/ftc sim "$SCENARIO" --steps "$STEPS" -q --out "$TMP/sim" > /dev/null
for f in trajectory.csv summary.json; do
  cmp "$TMP/sim/$f" "$TMP/dds/$f" || {
    echo "check-dist: $f of the dist build's lockstep run differs from the release build's ftc sim" >&2
    exit 1
  }
done
rows=$(($(wc -l < "$TMP/dds/trajectory.csv") - 1))
echo "check-dist: the dist build's lockstep run ($STEPS steps, $rows rows, ROS_DOMAIN_ID $domain) equals the release build's ftc sim byte for byte"
