#!/usr/bin/env bash
# A throw-away PKI for the TLS examples in this folder and the tests: a CA, the plant's
# server certificate, and client certificates for the controller and a read-only observer.
#
# TEST AND TRIALS ONLY: unencrypted keys, short-lived (2 days unless SNPID_CERT_DAYS), and the
# CA key written beside the leaf keys. A rig gets its certificates from the site's CA, with
# each key made on the host that uses it: docs/security.md, "A rig you can keep".
#
#   docs/security/make-test-certs.sh DIR [SAN]
#
# DIR gets
#   ca.pem, ca.key               the test CA (reused if DIR already holds both: more leaves, same CA)
#   plant.pem/.key               CN snpid-plant, subjectAltName SAN, extendedKeyUsage serverAuth only
#   controller.pem/.key          CN snpid-controller, clientAuth only, no subjectAltName
#   observer.pem/.key            CN snpid-observer, clientAuth only, no subjectAltName
# SAN is the plant's address(es) as the controller dials them (default IP:127.0.0.1,DNS:localhost;
# on a rig e.g. IP:192.168.1.20). Only the plant's certificate names the robot and may serve, so a
# controller or observer key cannot pose as the plant (the controller's TLS check refuses it).
# Needs the openssl command line (1.1.1 or 3.x). Any failure exits non-zero with the reason.
set -euo pipefail

die() { echo "make-test-certs.sh: error: $*" >&2; exit 1; }

dir=${1:-}
[[ -n "$dir" ]] || die "usage: make-test-certs.sh DIR [SAN]  (SAN default IP:127.0.0.1,DNS:localhost)"
san=${2:-IP:127.0.0.1,DNS:localhost}
days=${SNPID_CERT_DAYS:-2}
[[ "$days" =~ ^[0-9]+$ ]] && (( days >= 1 )) || die "SNPID_CERT_DAYS must be a whole number of days >= 1, got '$days'"
[[ "$san" =~ ^(IP|DNS):[^,]+(,(IP|DNS):[^,]+)*$ ]] || die "SAN must be IP:ADDR or DNS:NAME items separated by commas, got '$san'"
command -v openssl >/dev/null || die "the openssl command line is not installed"

mkdir -p "$dir" || die "cannot create $dir"
cd "$dir"
umask 077

log=$(mktemp)
trap 'rm -f "$log" ./*.csr ./*.ext' EXIT
# run CMD...: run openssl quietly; on failure show what it said and stop
run() {
  if ! "$@" >"$log" 2>&1; then
    echo "make-test-certs.sh: error: '$*' failed:" >&2
    sed 's/^/  openssl: /' "$log" >&2
    exit 1
  fi
}

if [[ -f ca.pem && -f ca.key ]]; then
  ca_note="reused the CA in $dir"
else
  run openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days "$days" \
    -keyout ca.key -out ca.pem -subj "/CN=snpid test CA" \
    -addext basicConstraints=critical,CA:TRUE -addext keyUsage=critical,keyCertSign,cRLSign
  ca_note="new CA"
fi

# leaf NAME COMMON_NAME EXTENDED_KEY_USAGE [SUBJECT_ALT_NAME]
leaf() {
  run openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout "$1.key" -out "$1.csr" -subj "/CN=$2"
  {
    printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=%s\n' "$3"
    [[ -z "${4:-}" ]] || printf 'subjectAltName=%s\n' "$4"
  } >"$1.ext"
  run openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca.key -set_serial "0x$(openssl rand -hex 8)" \
    -days "$days" -out "$1.pem" -extfile "$1.ext"
  rm -f "$1.csr" "$1.ext"
  # what a verifier will say: chain, purpose and validity, checked now
  local purpose=sslclient
  [[ "$3" == serverAuth ]] && purpose=sslserver
  run openssl verify -CAfile ca.pem -purpose "$purpose" "$1.pem"
}
leaf plant snpid-plant serverAuth "$san"
leaf controller snpid-controller clientAuth
leaf observer snpid-observer clientAuth
chmod 644 ./*.pem
echo "test certificates in $dir ($ca_note; plant SAN $san; valid $days days; TEST ONLY)"
