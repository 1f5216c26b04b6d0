#!/usr/bin/env bash
# Make a lab certificate authority and one certificate per identity, for Zenoh TLS.
#
#   deploy/security/make_certs.sh OUT_DIR ROUTER_ADDRESS[,MORE...] IDENTITY...
#
# ROUTER_ADDRESS: the names or IP addresses hosts use in tls/ADDRESS:7447 (they go in the
# router certificate, which clients check). Each IDENTITY gets IDENTITY.pem / IDENTITY.key with
# common name IDENTITY, which the router's access control matches under mutual TLS.
# An existing ca.pem / ca.key in OUT_DIR is reused, so hosts can be added later.
# Private keys are written mode 600: copy each host only its own key and ca.pem, never ca.key.
set -euo pipefail

if [ "$#" -lt 2 ]; then
    echo "usage: $0 OUT_DIR ROUTER_ADDRESS[,MORE...] [IDENTITY...]" >&2
    exit 2
fi
out=$1
router_addresses=$2
shift 2
days=${MARU_CERT_DAYS:-825}

mkdir -p "$out"
umask 077

alt_names() {
    local names=$1 entry result=""
    IFS=',' read -ra entries <<< "$names"
    for entry in "${entries[@]}"; do
        if [[ $entry =~ ^[0-9.]+$ || $entry == *:* ]]; then
            result+="IP:$entry,"
        else
            result+="DNS:$entry,"
        fi
    done
    echo "${result%,}"
}

issue() {
    local name=$1 san=$2
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
        -keyout "$out/$name.key" -out "$out/$name.csr" -subj "/CN=$name" 2>/dev/null
    printf "subjectAltName=%s\nextendedKeyUsage=serverAuth,clientAuth\n" "$san" > "$out/$name.ext"
    openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
        -CAcreateserial -out "$out/$name.pem" -days "$days" -extfile "$out/$name.ext" 2>/dev/null
    rm -f "$out/$name.csr" "$out/$name.ext"
    chmod 644 "$out/$name.pem"
    echo "$out/$name.pem ($san)"
}

if [ ! -f "$out/ca.pem" ]; then
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
        -keyout "$out/ca.key" -out "$out/ca.pem" -days "$days" -subj "/CN=maru-lab-ca" 2>/dev/null
    chmod 644 "$out/ca.pem"
    echo "$out/ca.pem (new lab CA; keep ca.key off the lab hosts)"
fi

issue router "$(alt_names "$router_addresses")"
for identity in "$@"; do
    issue "$identity" "DNS:$identity"
done
