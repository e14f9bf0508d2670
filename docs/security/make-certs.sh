#!/usr/bin/env bash
# A throw-away certificate authority and the certificates of bridge-mtls-acl.json5:
# bridge (the robot), operator (may drive), viewer (may read). The tests run this script.
# For a real robot keep ca.key offline and give each person their own certificate.
set -euo pipefail
cd "${1:-.}"
days=${DAYS:-30}
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
  -keyout ca.key -out ca.pem -days "$days" -subj "/CN=tb3-bridge test CA" 2>/dev/null
for name in bridge operator viewer; do
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -keyout "$name.key" -out "$name.csr" -subj "/CN=$name" 2>/dev/null
  printf 'subjectAltName=DNS:localhost,IP:127.0.0.1\n' > "$name.ext"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial \
    -out "$name.pem" -days "$days" -extfile "$name.ext" 2>/dev/null
  rm -f "$name.csr" "$name.ext"
done
