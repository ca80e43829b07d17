#!/usr/bin/env bash
# What DDS Security needs on this machine (README, "Secure graph"):
# the openssl command-line tool (`ftc keystore` makes keys, certificates
# and S/MIME signatures with it; the keystore test verifies them with it)
# and, to build RustDDS's `security` feature, the OpenSSL headers
# (libssl-dev) and pkg-config. Installs what is missing with apt-get
# (Debian/Ubuntu); idempotent, quiet when everything is there.
set -euo pipefail

missing=()
command -v openssl >/dev/null 2>&1 || missing+=(openssl)
command -v pkg-config >/dev/null 2>&1 || missing+=(pkg-config)
if ! { command -v pkg-config >/dev/null 2>&1 && pkg-config --exists openssl; }; then
  missing+=(libssl-dev)
fi
if [ "${#missing[@]}" -eq 0 ]; then
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "security-deps.sh: missing ${missing[*]} and no apt-get: install them by hand" >&2
  exit 1
fi
SUDO=()
if [ "$(id -u)" != 0 ]; then
  SUDO=(sudo -n)
fi
echo "security-deps.sh: installing ${missing[*]}" >&2
"${SUDO[@]}" apt-get update -qq
DEBIAN_FRONTEND=noninteractive "${SUDO[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
