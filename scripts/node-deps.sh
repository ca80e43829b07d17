#!/usr/bin/env bash
# The Node.js packages of the live view's test (tests/tests/live.rs):
# Foxglove's WebSocket client and ROS 2 message decoder, at the versions
# pinned in tests/node/package.json and package-lock.json, installed into
# build/node (FTC_NODE_DIR) with `npm ci`. Installs node and npm with
# apt-get first if they are missing. Cached: nothing is done when the lock
# file has not changed since the last install.
#
#   scripts/node-deps.sh [-q]
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DIR="${FTC_NODE_DIR:-$REPO/build/node}"
QUIET=0
[ "${1:-}" = "-q" ] && QUIET=1
say() { [ "$QUIET" = 1 ] || echo "node-deps: $*" >&2; }

if ! command -v node > /dev/null || ! command -v npm > /dev/null; then
  say "node or npm missing: apt-get install -y nodejs npm"
  SUDO=""
  [ "$(id -u)" = 0 ] || SUDO="sudo"
  $SUDO apt-get update -q > /dev/null
  $SUDO apt-get install -y -q nodejs npm > /dev/null
fi
major="$(node -e 'process.stdout.write(process.versions.node.split(".")[0])')"
if [ "$major" -lt 18 ]; then
  echo "node-deps: node $(node --version) is too old (18 or newer needed)" >&2
  exit 1
fi

mkdir -p "$DIR"
if [ -d "$DIR/node_modules" ] && cmp -s "$REPO/tests/node/package-lock.json" "$DIR/package-lock.json"; then
  say "up to date in $DIR"
  exit 0
fi
cp "$REPO/tests/node/package.json" "$REPO/tests/node/package-lock.json" "$DIR/"
say "npm ci in $DIR"
(cd "$DIR" && npm ci --ignore-scripts --no-audit --no-fund --loglevel=error > /dev/null)
say "installed: $(cd "$DIR" && node -e 'const p=require("./package.json");console.log(Object.entries(p.dependencies).map(([k,v])=>k+"@"+v).join(" "))')"
