#!/usr/bin/env bash
# Checks that third_party/<crate> is exactly the published crate plus the
# stored patches (third_party/patches/<crate>/NN-*.patch, in order; what each
# one is for: third_party/README.md).
#
#   scripts/check-patches.sh                      # both crates
#   scripts/check-patches.sh rustdds              # one
#   scripts/check-patches.sh --version rustdds=0.15.2 --keep /tmp/up rustdds
#
# For each crate: downloads <name>-<version>.crate from static.crates.io
# (version: third_party/<crate>/Cargo.toml, or --version), verifies its
# SHA-256 against Cargo.lock's `checksum` for that name and version if the
# lock has one (a [patch]ed crate has none), else against the crates.io
# index's `cksum`, unpacks it into a temp dir, removes what third_party
# deliberately omits (OMIT below), applies the patches with `git apply` and
# compares the result with third_party/<crate> (`diff -r`). Exits non-zero
# listing the differing files, or the patch that does not apply.
#
# Upgrading: `--version NAME=NEW --keep DIR NAME` applies the patches to the
# new release with --reject (DIR/NAME keeps the tree and any *.rej); fix the
# rejects there, copy the tree to third_party/NAME, regenerate the patches
# and rerun this script until it passes.
#
# Needs python3 (download, checksum, unpack), git (apply) and diff.
# Options:
#   --version NAME=VER  check against another published version
#   --keep DIR          leave the patched tree in DIR/NAME
#   -h, --help
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
CACHE="${FTC_CRATE_CACHE:-$REPO/target/third_party/crates}"

# What third_party/<crate> deliberately omits from the published crate
# (paths relative to the crate root): upstream's examples, integration
# tests, CI and tooling files, none of which the workspace builds. Their
# [[example]]/[[test]]/[[bin]] targets are removed from Cargo.toml by each
# crate's patch 00.
declare -A OMIT=(
  [rustdds]=".cargo_vcs_info.json .github .gitignore Cargo.toml.orig
    PANIC_HARDENING_TODO.md SECURITY.md examples interop pause-multicast.sh
    prepare-for-commit.sh run_cargo_tests.sh rustfmt.toml scripts tests"
  [ros2-client]=".cargo .cargo_vcs_info.json .github .gitignore
    Cargo.toml.orig docs examples interop prepare-for-commit.sh rustfmt.toml
    tests"
)

declare -A VERSION=()
KEEP=""
CRATES=()
while [ $# -gt 0 ]; do
  case "$1" in
    --version) VERSION[${2%%=*}]="${2#*=}"; shift 2 ;;
    --keep) KEEP="$2"; shift 2 ;;
    -h|--help) sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "$0"; exit 0 ;;
    -*) echo "check-patches.sh: unknown option: $1 (see --help)" >&2; exit 2 ;;
    *) CRATES+=("$1"); shift ;;
  esac
done
[ ${#CRATES[@]} -gt 0 ] || CRATES=(rustdds ros2-client)

for tool in python3 git diff; do
  command -v "$tool" > /dev/null || { echo "check-patches.sh: needs $tool" >&2; exit 1; }
done

TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
mkdir -p "$CACHE"

# fetch NAME VERSION DEST_DIR: download (cached), verify, unpack into
# DEST_DIR/NAME-VERSION.
fetch() {
  python3 - "$1" "$2" "$3" "$CACHE" "$REPO/Cargo.lock" << 'EOF'
import hashlib, json, os, re, sys, tarfile, urllib.request
name, version, dest, cache, lock = sys.argv[1:]
def get(url):
    req = urllib.request.Request(url, headers={"User-Agent": "ftc-mas check-patches.sh"})
    with urllib.request.urlopen(req, timeout=60) as r:
        return r.read()
want, origin = None, None
with open(lock) as f:
    for block in f.read().split("[[package]]")[1:]:
        field = dict(re.findall(r'^(name|version|checksum) = "([^"]*)"$', block, re.M))
        if field.get("name") == name and field.get("version") == version and "checksum" in field:
            want, origin = field["checksum"], "Cargo.lock"
if want is None:
    n = name.lower()
    prefix = {1: "1", 2: "2", 3: f"3/{n[0]}"}.get(len(n), f"{n[:2]}/{n[2:4]}")
    for line in get(f"https://index.crates.io/{prefix}/{n}").decode().splitlines():
        entry = json.loads(line)
        if entry["vers"] == version:
            want, origin = entry["cksum"], "the crates.io index"
    if want is None:
        sys.exit(f"check-patches.sh: {name} {version} is not on crates.io")
path = os.path.join(cache, f"{name}-{version}.crate")
data = open(path, "rb").read() if os.path.exists(path) else b""
if hashlib.sha256(data).hexdigest() != want:
    data = get(f"https://static.crates.io/crates/{name}/{name}-{version}.crate")
    got = hashlib.sha256(data).hexdigest()
    if got != want:
        sys.exit(f"check-patches.sh: {name}-{version}.crate: sha256 {got}, {origin} says {want}")
    with open(path + ".part", "wb") as f:
        f.write(data)
    os.replace(path + ".part", path)
print(f"{name} {version}: sha256 matches {origin}")
with tarfile.open(path) as t:
    if hasattr(tarfile, "data_filter"):
        t.extractall(dest, filter="data")
    else:  # Python < 3.11.4: check the member paths ourselves
        for m in t.getmembers():
            if m.name.startswith("/") or ".." in m.name.split("/") or not (m.isfile() or m.isdir()):
                sys.exit(f"check-patches.sh: {path}: unexpected member {m.name}")
        t.extractall(dest)
EOF
}

status=0
for crate in "${CRATES[@]}"; do
  ours="$REPO/third_party/$crate"
  patches="$REPO/third_party/patches/$crate"
  [ -d "$ours" ] && [ -d "$patches" ] && [ -n "${OMIT[$crate]+x}" ] \
    || { echo "check-patches.sh: unknown crate $crate" >&2; exit 2; }
  version="${VERSION[$crate]:-$(sed -n 's/^version = "\(.*\)"$/\1/p' "$ours/Cargo.toml" | head -n 1)}"
  fetch "$crate" "$version" "$TMP"
  tree="$TMP/$crate-$version"
  for p in ${OMIT[$crate]}; do rm -rf "${tree:?}/$p"; done
  applied=1
  for p in "$patches"/*.patch; do
    # git apply relative to the tree, whatever repository $TMP is in.
    if ! (cd "$tree" && git --git-dir=/nonexistent apply --whitespace=nowarn \
          ${KEEP:+--reject} "$p"); then
      echo "FAIL $crate: $(basename "$p") does not apply to $crate $version" >&2
      applied=0
      [ -n "$KEEP" ] || break
    fi
  done
  if [ -n "$KEEP" ]; then
    mkdir -p "$KEEP" && rm -rf "${KEEP:?}/$crate" && cp -r "$tree" "$KEEP/$crate"
    echo "$crate: patched tree in $KEEP/$crate"
  fi
  if [ "$applied" = 0 ]; then status=1; continue; fi
  if diff -r "$tree" "$ours" > "$TMP/$crate.diff"; then
    echo "ok   $crate $version + $(ls "$patches"/*.patch | wc -l) patches == third_party/$crate"
  else
    echo "FAIL $crate: third_party/$crate is not $crate $version + third_party/patches/$crate:" >&2
    diff -rq "$tree" "$ours" | sed "s|$TMP/||; s|$REPO/||" >&2 || true
    status=1
  fi
done
exit $status
