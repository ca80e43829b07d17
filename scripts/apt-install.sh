#!/usr/bin/env bash
# Installs Debian packages with apt-get (with sudo -n when not root), for
# the scripts that check what a test needs (security-deps.sh,
# net-deps.sh): `apt-install.sh WHO PKG...`, WHO naming the caller in
# its messages. Nothing to do without packages.
set -euo pipefail
who="$1"
shift
[ $# -gt 0 ] || exit 0
if ! command -v apt-get >/dev/null 2>&1; then
  echo "$who: missing $* and no apt-get: install them by hand" >&2
  exit 1
fi
SUDO=()
if [ "$(id -u)" != 0 ]; then
  SUDO=(sudo -n)
fi
echo "$who: installing $*" >&2
"${SUDO[@]}" apt-get update -qq
DEBIAN_FRONTEND=noninteractive "${SUDO[@]}" apt-get install -y -qq --no-install-recommends "$@"
