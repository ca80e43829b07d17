#!/usr/bin/env bash
# Makes docs/foxglove/screenshot.png: Lichtblick (the open fork of Foxglove
# Studio), built from source, showing the layout docs/foxglove/ftc.json with
# live data from a running `ftc launch --live`. Not run by CI.
#
#   scripts/live-screenshot.sh LICHTBLICK_SRC [OUT.png]
#
# LICHTBLICK_SRC: a Lichtblick source tree (github.com/lichtblick-suite/
# lichtblick, e.g. `git archive HEAD | tar -x -C DIR`), outside this repo;
# LB_COMMIT names its commit where it is not a git work tree.
# What it needs:
#   - node 20 with corepack (yarn 4 is fetched by corepack from the npm
#     registry: COREPACK_NPM_REGISTRY), python3, chromium (Debian's:
#     `apt-get install -y chromium`; CHROMIUM=path to use another), and
#     optionally pngquant or optipng to shrink the PNG;
#   - about 3 GB of disk for node_modules and several GB of memory for
#     webpack (NODE_OPTIONS=--max-old-space-size=8192 is set);
#   - the ftc binaries: FTC=path/to/ftc (default target/release/ftc; the
#     node binaries next to it);
#   - ports 8765 (the live view) and LB_PORT (default 8766) free on 127.0.0.1.
# Steps: yarn install and `yarn web:build:dev` in LICHTBLICK_SRC (skipped when
# LICHTBLICK_SRC/web/.webpack/index.html exists), serve web/.webpack and the
# layout on http://127.0.0.1:LB_PORT, open Lichtblick in headless chromium
# (puppeteer-core, installed with npm into a temporary directory) at
#   ?ds=foxglove-websocket&ds.url=ws://127.0.0.1:8765&layoutUrl=.../ftc.json
# then launch the graph (realtime, 20 ms, 3000 steps, --live; Lichtblick
# connects on its next retry), wait WAIT_S seconds (default 40) while the
# plots fill, take a 1600x1000 screenshot, stop the graph and the server.
# Heavy steps run under `nice -n 19`.
#
# LB_PINS=1 (the default) pins five packages the registry mirror used here
# lacked at Lichtblick's locked versions to the newest it had, with yarn
# `resolutions` (@lichtblick/tsconfig 1.0.0, @lichtblick/rosbag2(-web) 1.0.0,
# flatbuffers_reflection 0.0.7, @lichtblick/eslint-plugin 1.0.4): none of
# them is used by the WebSocket connection or the Plot and Raw Messages
# panels; and, for that older tsconfig, "ignoreDeprecations": "6.0" (with it
# webpack compiles with no error). LB_PINS=0 installs Lichtblick's lock file
# as it is.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
LB="$(cd "${1:?usage: scripts/live-screenshot.sh LICHTBLICK_SRC [OUT.png]}" && pwd)"
OUT="${2:-$REPO/docs/foxglove/screenshot.png}"
FTC="${FTC:-$REPO/target/release/ftc}"
LB_PORT="${LB_PORT:-8766}"
WAIT_S="${WAIT_S:-40}"
CHROMIUM="${CHROMIUM:-$(command -v chromium || command -v chromium-browser)}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-177}"
export NODE_OPTIONS="--max-old-space-size=8192"
export COREPACK_NPM_REGISTRY="${COREPACK_NPM_REGISTRY:-https://registry.npmjs.org}"
export COREPACK_ENABLE_DOWNLOAD_PROMPT=0
# Nothing outside the npm registry: no Electron, Playwright or Puppeteer
# browser downloads, no git hooks.
export ELECTRON_SKIP_BINARY_DOWNLOAD=1 PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 \
  PUPPETEER_SKIP_DOWNLOAD=1 HUSKY=0
say() { echo "live-screenshot: $*" >&2; }

WORK="$(mktemp -d /tmp/ftc-live-screenshot.XXXXXX)"
PIDS=()
cleanup() {
  # SIGTERM: the launcher stops its nodes as on Ctrl-C (a background job of
  # a script ignores SIGINT).
  for p in "${PIDS[@]}"; do kill -TERM "$p" 2> /dev/null || true; done
  wait 2> /dev/null || true
}
trap cleanup EXIT

# corepack's yarn shim in a directory of our own (no global `corepack enable`).
mkdir -p "$WORK/bin"
corepack enable --install-directory "$WORK/bin"
export PATH="$WORK/bin:$PATH"

cd "$LB"
LB_COMMIT="${LB_COMMIT:-$(git -C "$LB" rev-parse --short HEAD 2> /dev/null || echo unknown)}"
LB_VERSION="$(node -p 'require("./package.json").version')"
say "Lichtblick $LB_VERSION ($LB_COMMIT) in $LB"
if [ ! -f web/.webpack/index.html ]; then
  if [ "${LB_PINS:-1}" = 1 ]; then
    node -e '
      const fs = require("fs");
      const p = JSON.parse(fs.readFileSync("package.json", "utf8"));
      Object.assign(p.resolutions, {
        "@lichtblick/eslint-plugin": "1.0.4", "@lichtblick/tsconfig": "1.0.0",
        "@lichtblick/rosbag2-web": "1.0.0", "@lichtblick/rosbag2": "1.0.0",
        "flatbuffers_reflection": "0.0.7" });
      fs.writeFileSync("package.json", JSON.stringify(p, null, 2) + "\n");'
  fi
  say "yarn install"
  t0=$(date +%s)
  nice -n 19 yarn install > "$WORK/yarn-install.log" 2>&1 || {
    tail -30 "$WORK/yarn-install.log" >&2
    exit 1
  }
  if [ "${LB_PINS:-1}" = 1 ]; then
    # @lichtblick/tsconfig 1.0.0 has "moduleResolution": "node", which
    # TypeScript 6 reports on every file (TS5107) unless told, as it says:
    sed -i 's/"moduleResolution": "node",/"moduleResolution": "node", "ignoreDeprecations": "6.0",/' \
      node_modules/@lichtblick/tsconfig/base.json
  fi
  say "yarn web:build:dev (webpack)"
  if ! nice -n 19 yarn web:build:dev > "$WORK/webpack.log" 2>&1; then
    # A development build emits its bundle despite type errors (the type
    # check runs beside the transpiler): go on if it did, and say so.
    grep -v 'webpack.Progress' "$WORK/webpack.log" | grep -E 'compiled with|TS[0-9]+:' | sort | uniq -c |
      sort -rn | head -10 >&2
    [ -f web/.webpack/index.html ] || exit 1
    say "webpack reported errors (in $WORK/webpack.log); the bundle was emitted"
  fi
  say "installed and built in $(($(date +%s) - t0)) s"
fi

# The app and the layout from one origin, with the headers Lichtblick's own
# dev server and deployment send.
cp "$REPO/docs/foxglove/ftc.json" "$WORK/ftc.json"
cat > "$WORK/serve.py" << 'EOF'
import functools, http.server, os, sys
root, extra, port = sys.argv[1], sys.argv[2], int(sys.argv[3])
class H(http.server.SimpleHTTPRequestHandler):
    def translate_path(self, path):
        if path.split("?")[0] == "/ftc.json":
            return extra
        return super().translate_path(path)
    def end_headers(self):
        self.send_header("Cross-Origin-Opener-Policy", "same-origin")
        self.send_header("Cross-Origin-Embedder-Policy", "credentialless")
        self.send_header("Cache-Control", "no-store")
        super().end_headers()
    def log_message(self, *a):
        pass
http.server.ThreadingHTTPServer(("127.0.0.1", port), functools.partial(H, directory=root)).serve_forever()
EOF
python3 "$WORK/serve.py" "$LB/web/.webpack" "$WORK/ftc.json" "$LB_PORT" &
PIDS+=($!)

# puppeteer-core, driving the system's chromium (it downloads no browser).
say "npm install puppeteer-core"
(cd "$WORK" && npm init -y > /dev/null && nice -n 19 npm install --no-audit --no-fund \
  --loglevel=error puppeteer-core@24 > /dev/null)


cat > "$WORK/shot.js" << 'EOF'
const puppeteer = require("puppeteer-core");
const [chromium, url, out, waitS, logFile, readyFile, goFile] = process.argv.slice(2);
const fs = require("fs");
const log = (s) => fs.appendFileSync(logFile, s + "\n");
(async () => {
  const browser = await puppeteer.launch({
    executablePath: chromium,
    headless: true,
    userDataDir: fs.mkdtempSync(require("path").join(require("path").dirname(logFile), "chromium-")),
    args: ["--no-sandbox", "--window-size=1600,1000", "--force-color-profile=srgb",
      "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
    defaultViewport: { width: 1600, height: 1000 },
  });
  const page = await browser.newPage();
  page.on("console", (m) => log(`console.${m.type()}: ${m.text()}`));
  page.on("pageerror", (e) => log(`pageerror: ${e}`));
  await page.goto(url, { waitUntil: "load", timeout: 120000 });
  // Hide the left sidebar (panel settings) so that the layout has the width.
  const button = await page.waitForSelector('[data-testid="left-sidebar-button"]', { timeout: 60000 });
  await new Promise((r) => setTimeout(r, 3000));
  await button.click();
  await page.mouse.move(300, 20); // off the button (its tooltip) and off the plots
  // Lichtblick retries the connection every 3 s: the graph starts now.
  fs.writeFileSync(readyFile, "");
  while (!fs.existsSync(goFile)) await new Promise((r) => setTimeout(r, 200));
  const t0 = Date.now();
  while (Date.now() - t0 < Number(waitS) * 1000) {
    await new Promise((r) => setTimeout(r, 5000));
    const s = Math.round((Date.now() - t0) / 1000);
    const text = await page.evaluate(() => document.body.innerText.slice(0, 300).replace(/\n/g, " | "));
    log(`t=${s}s: ${text}`);
  }
  await page.screenshot({ path: out });
  await browser.close();
})().catch((e) => { console.error(e); process.exit(1); });
EOF
ENC() { python3 -c 'import sys, urllib.parse; print(urllib.parse.quote(sys.argv[1], safe=""))' "$1"; }
URL="http://127.0.0.1:$LB_PORT/?ds=foxglove-websocket&ds.url=$(ENC ws://127.0.0.1:8765)&layoutUrl=$(ENC "http://127.0.0.1:$LB_PORT/ftc.json")"
say "chromium at $URL (browser log in $WORK/browser.log)"
(cd "$WORK" && exec nice -n 19 node shot.js "$CHROMIUM" "$URL" "$WORK/raw.png" "$WAIT_S" "$WORK/browser.log" \
  "$WORK/ready" "$WORK/go") &
SHOT=$!
for _ in $(seq 180); do [ -e "$WORK/ready" ] && break; sleep 1; done
[ -e "$WORK/ready" ] || { say "Lichtblick did not load, see $WORK/browser.log"; exit 1; }

say "ftc launch (ROS_DOMAIN_ID=$ROS_DOMAIN_ID), log in $WORK/launch.log; screenshot in $WAIT_S s"
(cd "$REPO" && exec "$FTC" launch params/paper_tuned.yaml --mode realtime --period-ms 20 \
  --steps 3000 --live --out "$WORK/run") > "$WORK/launch.log" 2>&1 &
PIDS+=($!)
FTC_PID=$!
touch "$WORK/go"
wait "$SHOT"
# The run goes on to its end (3000 steps): its summary says how it kept time.
wait "$FTC_PID" || say "ftc launch failed, see $WORK/launch.log"
grep -E '^realtime mode:' "$WORK/launch.log" >&2 || true

if command -v pngquant > /dev/null; then
  pngquant --quality 70-95 --speed 1 --force --output "$OUT" "$WORK/raw.png"
else
  cp "$WORK/raw.png" "$OUT"
fi
command -v optipng > /dev/null && optipng -quiet -o2 "$OUT"
say "wrote $OUT ($(stat -c %s "$OUT") bytes), Lichtblick $LB_VERSION ($LB_COMMIT)"
