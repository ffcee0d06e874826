#!/usr/bin/env bash
# Fleet certificates for TLS with mutual authentication: why this file exists.
# The router (deploy/zenohd.json5) admits only certificates signed by the
# fleet CA and keys every access-control rule on the certificate's common
# name (CN), so each node needs its own certificate with the right CN:
#   router          CN demine-router, subjectAltName = the names clients dial
#   base station    CN base-<base_id>      (e.g. base-tent)
#   robot           CN <robot_id>          (e.g. husky-1)
#
# Usage (run on a trusted machine, the CA key never leaves it):
#   deploy/make-certs.sh ca                      create the fleet CA (once)
#   deploy/make-certs.sh router [NAME...]        router cert, default NAME router.demine.lan
#   deploy/make-certs.sh base BASE_ID            base-station cert, CN base-BASE_ID
#   deploy/make-certs.sh robot ROBOT_ID          robot cert, CN ROBOT_ID
#   deploy/make-certs.sh all                     CA, router, base "tent", robots husky-1 husky-2
# Each node gets a folder under $CERTS_DIR (default ./certs) holding ca.crt and
# its own certificate and key; copy that folder to /etc/demine/certs/ on the
# node (mode 0700, key 0600). Keys are EC P-256 (PKCS#8 PEM).
# Environment: CERTS_DIR (output folder), DAYS (validity, default 825).
set -euo pipefail

CERTS_DIR=${CERTS_DIR:-certs}
DAYS=${DAYS:-825}
CA_DIR="$CERTS_DIR/ca"

die() { echo "make-certs: $*" >&2; exit 1; }

command -v openssl >/dev/null 2>&1 || die "openssl is required"

# Ids must be a single zenoh key chunk, as protocol::valid_robot_id demands.
check_id() {
  [[ "$1" =~ ^[A-Za-z0-9_-]{1,64}$ ]] || die "id '$1' must be 1-64 of A-Z a-z 0-9 - _"
}

make_ca() {
  if [[ -f "$CA_DIR/ca.key" ]]; then
    echo "CA exists: $CA_DIR (remove it to start a new fleet)"
    return
  fi
  mkdir -p "$CA_DIR"
  chmod 700 "$CA_DIR"
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$CA_DIR/ca.key" 2>/dev/null
  chmod 600 "$CA_DIR/ca.key"
  openssl req -x509 -new -key "$CA_DIR/ca.key" -sha256 -days "$((DAYS * 2))" \
    -subj "/O=demine/CN=demine fleet CA" \
    -addext "basicConstraints=critical,CA:TRUE" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$CA_DIR/ca.crt"
  echo "CA: $CA_DIR/ca.crt"
}

# issue FOLDER FILE_STEM CN SAN...: a leaf certificate signed by the CA.
issue() {
  local folder=$1 stem=$2 cn=$3
  shift 3
  [[ -f "$CA_DIR/ca.key" ]] || die "no CA in $CA_DIR: run '$0 ca' first"
  local out="$CERTS_DIR/$folder"
  mkdir -p "$out"
  chmod 700 "$out"
  local san="" name
  for name in "$@"; do
    if [[ "$name" =~ ^[0-9.]+$ || "$name" == *:* ]]; then
      san+="IP:$name,"
    else
      san+="DNS:$name,"
    fi
  done
  local ext
  ext=$(mktemp)
  trap 'rm -f "$ext"' RETURN
  {
    echo "basicConstraints=critical,CA:FALSE"
    echo "keyUsage=critical,digitalSignature"
    echo "extendedKeyUsage=serverAuth,clientAuth"
    echo "subjectAltName=${san%,}"
  } >"$ext"
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$out/$stem.key" 2>/dev/null
  chmod 600 "$out/$stem.key"
  openssl req -new -key "$out/$stem.key" -subj "/O=demine/CN=$cn" -out "$out/$stem.csr"
  openssl x509 -req -in "$out/$stem.csr" -CA "$CA_DIR/ca.crt" -CAkey "$CA_DIR/ca.key" \
    -CAcreateserial -sha256 -days "$DAYS" -extfile "$ext" -out "$out/$stem.crt" 2>/dev/null
  rm -f "$out/$stem.csr"
  cp "$CA_DIR/ca.crt" "$out/ca.crt"
  echo "$cn: $out/$stem.crt"
}

cmd=${1:-}
[[ $# -gt 0 ]] && shift
case "$cmd" in
  ca) make_ca ;;
  router)
    [[ $# -gt 0 ]] || set -- router.demine.lan
    issue router router demine-router "$@"
    ;;
  base)
    [[ $# -eq 1 ]] || die "usage: $0 base BASE_ID"
    check_id "$1"
    issue "base-$1" base "base-$1" "base-$1"
    ;;
  robot)
    [[ $# -eq 1 ]] || die "usage: $0 robot ROBOT_ID"
    check_id "$1"
    issue "$1" robot "$1" "$1"
    ;;
  all)
    make_ca
    issue router router demine-router router.demine.lan localhost 127.0.0.1
    issue base-tent base base-tent base-tent
    for r in husky-1 husky-2; do issue "$r" robot "$r" "$r"; done
    ;;
  *)
    sed -n '2,19p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
    ;;
esac
