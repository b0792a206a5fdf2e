#!/usr/bin/env bash
# A private certificate authority and the mesh's credentials, made with the openssl CLI.
#
#   deploy/certs/make_certs.sh [--out DIR] [--hosts "HOST ..."] [--days N] PRINCIPAL ...
#
# `make certs` calls it with every principal of the mesh (python -m services.mesh.secure
# principals): each gets a client certificate whose common name is its name, a private key and
# a random password; the router gets a server certificate valid for 127.0.0.1, localhost and
# every --hosts entry (an IPv4/IPv6 address or a DNS name: what clients put in tls/HOST:7447).
# Out (DIR, default deploy/certs/out, git-ignored): ca.pem ca.key router.pem router.key
# NAME.pem NAME.key NAME.password and users.txt (the router's user:password dictionary).
#
# What exists is kept (the CA, keys and passwords that other hosts already hold), except the
# router's certificate, which is issued again so that its host list is the one given now.
# Delete DIR to start over. Keys and passwords are mode 600: copy to each host only its own.
set -euo pipefail

out=deploy/certs/out
hosts=""
days=825  # under the 825-day ceiling that TLS clients apply to server certificates
principals=()
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="$2"; shift 2 ;;
    --hosts) hosts="$2"; shift 2 ;;
    --days) days="$2"; shift 2 ;;
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    -*) echo "make_certs.sh: unknown option $1" >&2; exit 2 ;;
    *) principals+=("$1"); shift ;;
  esac
done
if [ ${#principals[@]} -eq 0 ]; then
  echo "make_certs.sh: name at least one principal (make certs names them all)" >&2; exit 2
fi
for name in "${principals[@]}" $hosts; do
  if ! [[ "$name" =~ ^[A-Za-z0-9_.:-]{1,64}$ ]]; then
    echo "make_certs.sh: '$name' is not a principal or host name (letters, digits, '_', '.', ':', '-')" >&2; exit 2
  fi
done

umask 077
mkdir -p "$out"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

key() { [ -s "$1" ] || openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

if [ ! -s "$out/ca.pem" ] || [ ! -s "$out/ca.key" ]; then
  key "$out/ca.key"
  openssl req -x509 -new -key "$out/ca.key" -sha256 -days 3650 -subj "/CN=lmdpgn mesh CA" -out "$out/ca.pem" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi

# issue NAME EXTENSIONS: a certificate for NAME's key, signed by the CA
issue() {
  local name=$1 ext=$2
  key "$out/$name.key"
  openssl req -new -key "$out/$name.key" -subj "/CN=$name" -out "$tmp/$name.csr" 2>/dev/null
  printf '%s\n' "basicConstraints=critical,CA:FALSE" "keyUsage=critical,digitalSignature" "$ext" >"$tmp/$name.ext"
  openssl x509 -req -in "$tmp/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial -days "$days" \
    -sha256 -extfile "$tmp/$name.ext" -out "$out/$name.pem" 2>/dev/null
}

san="IP:127.0.0.1,DNS:localhost"
for h in $hosts; do
  if [[ "$h" =~ ^[0-9.]+$ || "$h" == *:* ]]; then san="$san,IP:$h"; else san="$san,DNS:$h"; fi
done
issue router "extendedKeyUsage=serverAuth
subjectAltName=$san"

for name in "${principals[@]}"; do
  [ "$name" = router ] && continue
  [ -s "$out/$name.pem" ] || issue "$name" "extendedKeyUsage=clientAuth"
  [ -s "$out/$name.password" ] || openssl rand -hex 24 >"$out/$name.password"
done
: >"$tmp/users.txt"
for f in "$out"/*.password; do
  printf '%s:%s\n' "$(basename "$f" .password)" "$(cat "$f")" >>"$tmp/users.txt"
done
mv "$tmp/users.txt" "$out/users.txt"
rm -f "$out/ca.srl"
echo "credentials in $out: CA, router (${san//,/ }), ${principals[*]}"
