#!/usr/bin/env bash
# How often a test fails under load: runs one test of a test binary
# RUNS times in each of COPIES loops at once (COPIES runs side by side, as
# CI's parallel test binaries load the machine), each run with its own
# TMPDIR (the tests' ROS domain locks stay in /tmp, so side-by-side runs
# never share a domain). Prints each run's result and the count; keeps the
# TMPDIR (the run's logs and bag) of each failed run under OUT, removes the
# others.
#
#   scripts/loop-test.sh BINARY TEST [RUNS] [COPIES] [OUT]   (RUNS 20, COPIES 3, OUT a new temp dir)
#   RUST_LOG=warn,netsim_node=debug scripts/loop-test.sh dds_respawn killed_relay_comes_back_and_the_run_completes 15 3
#
# BINARY is a test file's name (tests/tests/BINARY.rs); it is built first
# (release, with the security feature, as CI builds it). The node
# binaries the test starts are the release ones: build them first
# (cargo build --release --workspace --features ftc_rosnode/security).
# RUST_LOG (default warn) is passed to the test and the nodes it starts.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BINARY="${1:?BINARY (a test file name, e.g. dds_respawn)}"
TEST="${2:?TEST (a test function name)}"
RUNS="${3:-20}"
COPIES="${4:-3}"
OUT="${5:-$(mktemp -d)}"
mkdir -p "$OUT"
cd "$REPO"
BIN="$(cargo test --release --features ftc_rosnode/security -p ftc_tests --test "$BINARY" --no-run --message-format=json 2> /dev/null \
  | python3 -c 'import json,sys
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == sys.argv[1]:
        print(m["executable"])' "$BINARY")"
[ -x "$BIN" ] || { echo "no test binary for $BINARY" >&2; exit 2; }
export RUST_LOG="${RUST_LOG:-warn}"
one_loop() {
  local c="$1" fails=0
  for i in $(seq "$RUNS"); do
    local d="$OUT/$c-$i"
    mkdir -p "$d"
    if TMPDIR="$d" "$BIN" "$TEST" --exact --test-threads 2 > "$d/out.txt" 2>&1; then
      echo "copy $c run $i: ok"
      rm -rf "$d"
    else
      echo "copy $c run $i: FAILED (kept in $d)"
      fails=$((fails + 1))
    fi
  done
  echo "$fails" > "$OUT/fails.$c"
}
for c in $(seq "$COPIES"); do
  one_loop "$c" &
done
wait
total=$(cat "$OUT"/fails.* | awk '{ s += $1 } END { print s }')
echo "$BINARY::$TEST: $total failed of $((RUNS * COPIES)) runs ($COPIES at once, RUST_LOG=$RUST_LOG) on $(nproc) cores, $(date -u +%FT%TZ); failed runs kept in $OUT"
