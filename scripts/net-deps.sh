#!/usr/bin/env bash
# What the several-hosts tests need (tests/tests/multihost.rs): ip(8)
# (iproute2: network namespaces, veth pairs, a bridge) and
# iptables-legacy (the lossy link: a share of the IP packets into a host
# dropped with the kernel's `statistic` match; this kernel has no netem).
# Installs what is missing with apt-get (Debian/Ubuntu); idempotent, quiet
# when everything is there.
set -euo pipefail

missing=()
command -v ip >/dev/null 2>&1 || missing+=(iproute2)
command -v iptables-legacy >/dev/null 2>&1 || missing+=(iptables)
if [ "${#missing[@]}" -eq 0 ]; then
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "net-deps.sh: missing ${missing[*]} and no apt-get: install them by hand" >&2
  exit 1
fi
SUDO=()
if [ "$(id -u)" != 0 ]; then
  SUDO=(sudo -n)
fi
echo "net-deps.sh: installing ${missing[*]}" >&2
"${SUDO[@]}" apt-get update -qq
DEBIAN_FRONTEND=noninteractive "${SUDO[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
