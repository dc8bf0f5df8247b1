#!/usr/bin/env bash
# Make a site CA and one certificate per service for zenoh mutual TLS.
# The certificate's common name is the service's identity in the router's access control
# (services/acl.py): planner, estimator, logger, mocap, imu, quad0, quad1, arm0, arm1, operator.
# usage: docker/zenoh/make-certs.sh OUT_DIR [ROUTER_HOSTNAME] [NAMES...]
set -euo pipefail
out=${1:?usage: make-certs.sh OUT_DIR [ROUTER_HOSTNAME] [NAMES...]}
host=${2:-router.rockwalk.local}
shift $(( $# >= 2 ? 2 : $# ))
names=("$@")
[ ${#names[@]} -gt 0 ] || names=(planner estimator logger mocap imu quad0 quad1 arm0 arm1 operator)
mkdir -p "$out"
cd "$out"
days=825
if [ ! -f ca.pem ]; then
  openssl req -x509 -newkey rsa:2048 -nodes -keyout ca-key.pem -out ca.pem -days 3650 \
    -subj "/CN=rockwalk-site-ca" >/dev/null 2>&1
fi
issue() {  # issue NAME SAN
  local name=$1 san=$2
  openssl req -newkey rsa:2048 -nodes -keyout "$name-key.pem" -out "$name.csr" \
    -subj "/CN=$name" >/dev/null 2>&1
  printf 'subjectAltName=%s\nextendedKeyUsage=serverAuth,clientAuth\n' "$san" > "$name.ext"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial \
    -out "$name.pem" -days $days -extfile "$name.ext" >/dev/null 2>&1
  rm -f "$name.csr" "$name.ext"
}
issue router "DNS:$host,DNS:localhost,IP:127.0.0.1"
for n in "${names[@]}"; do issue "$n" "DNS:$n"; done
chmod 600 ./*-key.pem
echo "certificates in $out: ca.pem, router.pem, ${names[*]/%/.pem}"
