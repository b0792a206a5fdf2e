#!/usr/bin/env bash
# make test-multihost: the secure mesh across Linux network namespaces (tests/multihost/multihost.py).
# Needs root and `ip netns`; where they are missing it says so, loudly, and exits 0 (a skip).
set -uo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}

skip() {
  echo "############################################################################" >&2
  echo "# SKIPPED make test-multihost: $1" >&2
  echo "# (it needs root and iproute2's ip netns to build its private network)" >&2
  echo "############################################################################" >&2
  exit 0
}

[ "$(id -u)" -eq 0 ] || skip "not root"
command -v ip >/dev/null || skip "no ip command (iproute2)"
command -v openssl >/dev/null || skip "no openssl command"
probe="lmdprobe$$"
ip netns add "$probe" 2>/dev/null || skip "ip netns add is refused here (no CAP_SYS_ADMIN, or no /run/netns)"
if ! ip -n "$probe" link add br-probe type bridge 2>/dev/null; then
  ip netns del "$probe"; skip "no bridge or veth inside a network namespace"
fi
ip netns del "$probe"

exec "$PY" tests/multihost/multihost.py "$@"
