#!/usr/bin/env bash
# Runs `ftc launch ARGS` with one node binary under heaptrack: the release
# binaries are copied to a temporary directory where NODE (agent_node,
# observer_node, controller_node, netsim_node, recorder_node, live_node) is
# a wrapper that starts the real one under `heaptrack -o OUT`. Every node
# of that binary writes OUT.<pid>.zst; read them with heaptrack_print
# (e.g. `heaptrack_print -M massif.out FILE` for the heap over time).
#
#   scripts/heaptrack-node.sh NODE OUT -- LAUNCH_ARGS...
#   scripts/heaptrack-node.sh netsim_node /tmp/ht/relay -- params/paper.yaml --mode lockstep --steps 20000 --no-record -q
#
# Needs the release build and heaptrack (Debian: apt-get install heaptrack).
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
NODE="${1:?NODE}"
OUT="${2:?OUT}"
shift 2
[ "${1:-}" = "--" ] && shift
command -v heaptrack > /dev/null || { echo "heaptrack not found (apt-get install heaptrack)" >&2; exit 2; }
BIN="$(mktemp -d)"
trap 'rm -rf "$BIN"' EXIT
for b in ftc agent_node observer_node controller_node netsim_node recorder_node live_node; do
  cp "$REPO/target/release/$b" "$BIN/"
done
[ -x "$BIN/$NODE" ] || { echo "no node binary $NODE" >&2; exit 2; }
mv "$BIN/$NODE" "$BIN/$NODE.real"
mkdir -p "$(dirname "$OUT")"
# heaptrack runs the node as its child, and the launcher signals only the
# process it started: the wrapper passes SIGINT/SIGTERM on to the node
# (with a plain exec the node outlived the launch, still in its domain).
cat > "$BIN/$NODE" <<WRAP
#!/bin/sh
heaptrack -o "$OUT.\$\$" "$BIN/$NODE.real" "\$@" &
hp=\$!
trap 'pkill -INT -P \$hp -f "$NODE.real"' INT TERM
while kill -0 \$hp 2> /dev/null; do wait \$hp; done
WRAP
chmod +x "$BIN/$NODE"
"$BIN/ftc" launch "$@"
