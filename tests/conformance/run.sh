#!/usr/bin/env bash
# The second-language wire check (see check.mjs). Run by `make test`.
# No node: says so loudly and exits 0. Installs the pinned packages (npm ci) only when
# node_modules is missing or package-lock.json changed since the last install, so a second run
# needs no network.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"

skip() {
    echo "######################################################################"
    echo "SKIPPED: $1 — the second-language wire check did not run"
    echo "######################################################################"
    exit 0
}

command -v node >/dev/null 2>&1 || skip "node not found"
major=$(node -p 'process.versions.node.split(".")[0]')
[ "$major" -ge 18 ] || skip "node $(node --version) is older than 18"

lock_hash() {
    node -e 'process.stdout.write(require("crypto").createHash("sha256").update(require("fs").readFileSync("package-lock.json")).digest("hex"))'
}

stamp=node_modules/.lmdpgn-lock-sha256
want=$(lock_hash)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    command -v npm >/dev/null 2>&1 || { echo "FAILED: node is here but npm is not, and tests/conformance/node_modules needs installing" >&2; exit 1; }
    echo "conformance: npm ci (node_modules missing or package-lock.json changed)"
    npm ci --silent --no-audit --no-fund
    printf '%s' "$want" >"$stamp"
fi

exec node check.mjs
