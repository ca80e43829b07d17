#!/usr/bin/env bash
# `ftc bench` against its numpy baseline (bench/numpy_baseline.py), on the
# benchmark ring of FOLLOWERS followers for STEPS steps.
#
# 1. builds the Rust binary (release);
# 2. makes, once, a venv with numpy at build/venv-bench;
# 3. proves the baseline runs the same step: with fixed delays of 1 step
#    (no randomness), `ftc sim` and the baseline must give the same
#    trajectory, every column of every step and agent, on a small ring and
#    on params/paper_tuned.yaml and params/general.yaml;
# 4. runs both benchmarks (random delays; each side its own RNG) and prints
#    ours / numpy / ratio and the machine.
#
# Environment: FOLLOWERS (1000), STEPS (2000), REPEAT (5, median reported),
# CHECK_FOLLOWERS (20), CHECK_STEPS (500).
set -euo pipefail
cd "$(dirname "$0")/.."

FOLLOWERS=${FOLLOWERS:-1000}
STEPS=${STEPS:-2000}
REPEAT=${REPEAT:-5}
CHECK_FOLLOWERS=${CHECK_FOLLOWERS:-20}
CHECK_STEPS=${CHECK_STEPS:-500}
VENV=build/venv-bench
WORK=build/bench
FTC=target/release/ftc
BASELINE=bench/numpy_baseline.py

echo "== building the Rust binary" >&2
cargo build --release -p ftc_launcher >&2

if ! "$VENV/bin/python" -c 'import numpy' 2>/dev/null; then
    echo "== creating $VENV with numpy" >&2
    [ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check numpy >&2
fi
PY="$VENV/bin/python"
mkdir -p "$WORK"

# Deterministic network for the equivalence check: every packet delayed by
# exactly one step, none lost (the channels share the network.* defaults).
FIXED=(-p network.delay:=fixed -p network.delay_fixed:=1 -p network.loss:=0.0)

check() { # name scenario.yaml
    local name=$1 yaml=$2
    "$FTC" export "$yaml" --json "$WORK/$name.json" "${FIXED[@]}"
    "$FTC" sim "$yaml" --quiet --out "$WORK/$name" "${FIXED[@]}"
    printf '%-18s ' "$name" >&2
    "$PY" "$BASELINE" --check "$WORK/$name/trajectory.csv" --scenario "$WORK/$name.json" >&2
}

echo "== equivalence check (fixed delay 1, no loss)" >&2
# The ring comes from `ftc bench` as JSON only; the baseline writes it back
# as a parameter file for `ftc sim`.
"$FTC" bench --followers "$CHECK_FOLLOWERS" --steps "$CHECK_STEPS" \
    --write-scenario "$WORK/ring_small.json"
"$PY" "$BASELINE" --write-yaml "$WORK/ring_small.yaml" --scenario "$WORK/ring_small.json"
check "ring_$CHECK_FOLLOWERS" "$WORK/ring_small.yaml"
check paper_tuned params/paper_tuned.yaml
check general params/general.yaml

echo "== benchmark: ring of $FOLLOWERS followers, $STEPS steps, median of $REPEAT" >&2
"$FTC" bench --followers "$FOLLOWERS" --steps "$STEPS" --write-scenario "$WORK/ring.json"
rust_out=$("$FTC" bench --followers "$FOLLOWERS" --steps "$STEPS" --repeat "$REPEAT")
echo "$rust_out" | sed 's/^/rust:  /' >&2
numpy_out=$("$PY" "$BASELINE" --scenario "$WORK/ring.json" --steps "$STEPS" --repeat "$REPEAT")
echo "$numpy_out" | sed 's/^/numpy: /' >&2

rate() { sed -n 's/^agent-steps\/s: *\([0-9.eE+]*\).*/\1/p' | tail -n 1; }
ours=$(echo "$rust_out" | rate)
theirs=$(echo "$numpy_out" | rate)
if [ -z "$ours" ] || [ -z "$theirs" ]; then
    echo "error: could not read agent-steps/s from the benchmark output" >&2
    exit 1
fi
cpu=$(sed -n 's/^model name[[:space:]]*: *//p' /proc/cpuinfo 2>/dev/null | head -n 1)
[ -n "$cpu" ] || cpu=$(uname -m)

echo "ours: $ours agent-steps/s"
echo "numpy: $theirs agent-steps/s"
"$PY" -c "import sys; print(f'ratio: {float(sys.argv[1]) / float(sys.argv[2]):.2f}')" "$ours" "$theirs"
echo "machine: nproc $(nproc), $cpu; numpy $("$PY" -c 'import numpy; print(numpy.__version__)'), $("$PY" -V 2>&1)"
