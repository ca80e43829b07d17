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
exec bash "$(dirname "${BASH_SOURCE[0]}")/apt-install.sh" security-deps.sh "${missing[@]}"
