#!/usr/bin/env bash
# The README's results table: runs every shipped scenario with `ftc sim`
# (and the ablations the paper's comparisons need) and prints Markdown.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p ftc_launcher
FTC=target/release/ftc
OUT=${OUT:-out/results}
mkdir -p "$OUT"
row() { # name scenario args...
    local name=$1 sc=$2; shift 2
    "$FTC" sim "params/$sc.yaml" --out "$OUT/$name" -q "$@"
    python3 - "$OUT/$name/summary.json" "$name" "$*" <<'PY'
import json, sys
s = json.load(open(sys.argv[1])); o = s["overall"]
f = lambda x: "-" if x is None else "%.4f" % x
faults = max((x["max_error_settled"] or 0.0) for x in s["faults"]) if s["faults"] else 0.0
print("| %s | `%s` | %.1f%% | %s | %s | %d | %.1e |" % (
    sys.argv[2], sys.argv[3] or "-", 100 * o["transmission_rate"], f(o["rms_tracking_error"]),
    f(o["max_tracking_error_settled"]), o["stalls"], faults))
PY
}
echo "| scenario | options | follower transmissions | rms tracking error | max tracking error, k >= settle | trigger stalls | max fault-estimate error (settled) |"
echo "|---|---|---|---|---|---|---|"
row paper paper
row paper-periodic paper --trigger periodic
row paper-periodic-ff paper --trigger periodic -p control.feedforward:=true
row paper-ff paper -p control.feedforward:=true
row paper_as_printed paper_as_printed
row paper_as_printed-periodic paper_as_printed --trigger periodic
row paper_tuned paper_tuned
row paper_tuned-no-ftc paper_tuned --no-ftc
row paper_tuned-no-delay-comp paper_tuned --no-delay-comp
row paper_tuned-no-prediction paper_tuned --no-prediction
row general general
echo
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'); settle step 250 for the 300-step scenarios, 333 for general"
