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
exec bash "$(dirname "${BASH_SOURCE[0]}")/apt-install.sh" net-deps.sh "${missing[@]}"
