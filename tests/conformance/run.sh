#!/usr/bin/env bash
# The second-language wire check (see check.mjs), then the same contract against a live simulator
# (see live.mjs). Run by `make test`.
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

status=0
node check.mjs || status=1

# The live check (live.mjs): a real router and the simulator for one built-in workspace on a free
# loopback port, started with the project's own command and stopped on exit, whatever happens.
root=$(cd ../.. && pwd)
py="$root/.venv/bin/python"
lmdpgn="$root/.venv/bin/lmdpgn"
if [ ! -x "$lmdpgn" ]; then
    echo "######################################################################"
    echo "SKIPPED: no $lmdpgn (make install) — the live wire check did not run"
    echo "######################################################################"
    exit "$status"
fi
port=$("$py" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
endpoint="tcp/127.0.0.1:$port"
prefix="conformance$port"
logs=$(mktemp -d)
run="$logs/run"
stop() {
    "$lmdpgn" down --run-dir "$run" >/dev/null 2>&1 || true
    rm -rf "$logs"
}
trap stop EXIT
# `lmdpgn up`'s own start (services/mesh/processes.py), with the simulator alone: the router first, the
# simulator once the router accepts connections, each waited for until live (60 s at most)
if ! (cd "$root" && "$py" - "$endpoint" "$prefix" "$run" <<'PY'
import sys
from pathlib import Path

from services.mesh import processes
from services.mesh.config import MeshConfig

endpoint, prefix, run = sys.argv[1:]
cfg = MeshConfig(connect=[endpoint], listen=[endpoint], prefix=prefix)
try:
    processes.up(cfg, ["apartment"], timeout=60.0, run_dir=Path(run),
                 services=[("sim", "sim", ["serve", "sim", "--workspace", "apartment"])])
except Exception as exc:  # NoReply names the process and its log
    sys.exit(f"FAIL  live mesh: {exc}")
PY
); then
    echo "FAIL  live mesh: the router and the simulator did not start; their logs:" >&2
    tail -n 20 "$run"/logs/*.log >&2
    exit 1
fi
# live.mjs waits for the simulator's liveliness token (60 s at most) before its first request
if ! node live.mjs --connect "$endpoint" --prefix "$prefix" --service sim --workspace apartment --python "$py"; then
    status=1
    echo "live check failed; the services' logs:" >&2
    tail -n 20 "$run"/logs/*.log >&2
fi
exit "$status"
