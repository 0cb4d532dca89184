#!/usr/bin/env bash
# A certificate authority and one certificate per zentrack identity, for mutual TLS.
#
#   deploy/make-certs.sh OUTDIR [NAME[=SAN,SAN...]]...
#
# With no NAME: router-a, router-b, planner, controller, robot-sim.
# Each NAME gets OUTDIR/NAME.pem (certificate, CN=NAME) and OUTDIR/NAME.key
# (private key, mode 600), signed by OUTDIR/ca.pem. The CN is the identity the
# routers' access-control policy names (cert_common_names). The SANs are what
# a connecting side checks against the host name or IP address in its endpoint
# (tls/host-a:7447): give a router every name and address it is reached by,
# e.g.  router-a=DNS:host-a,DNS:host-a.fleet.lan,IP:10.0.0.1
# Without SANs a certificate gets DNS:NAME,DNS:localhost,IP:127.0.0.1.
#
# An existing OUTDIR/ca.pem + ca.key is reused (so that certificates added
# later are signed by the same CA); certificates of the NAMEs given are
# always issued anew. Keys are ECDSA P-256. Validity: ZT_CERT_DAYS (365).
#
# Keep ca.key off the fleet's hosts: copy to each host only ca.pem and that
# host's own NAME.pem/NAME.key.
set -euo pipefail

if [[ $# -lt 1 || "$1" == "-h" || "$1" == "--help" ]]; then
    sed -n '2,19p' "$0" | sed 's/^# \{0,1\}//'
    exit $(( $# < 1 ? 2 : 0 ))
fi
command -v openssl >/dev/null || { echo "make-certs.sh: openssl not found" >&2; exit 1; }

out=$1
shift
names=("$@")
if [[ ${#names[@]} -eq 0 ]]; then
    names=(router-a router-b planner controller robot-sim)
fi
days=${ZT_CERT_DAYS:-365}

mkdir -p "$out"
umask 077
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

if [[ -f "$out/ca.pem" && -f "$out/ca.key" ]]; then
    echo "reusing CA $out/ca.pem"
else
    openssl req -x509 -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$out/ca.key" -out "$out/ca.pem" -days "$days" -subj "/CN=zentrack-ca" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -addext "subjectKeyIdentifier=hash" 2>/dev/null
    chmod 644 "$out/ca.pem"
    echo "created CA $out/ca.pem"
fi

for spec in "${names[@]}"; do
    name=${spec%%=*}
    if [[ ! "$name" =~ ^[A-Za-z0-9][A-Za-z0-9._-]*$ ]]; then
        echo "make-certs.sh: bad name '$name' (letters, digits, . _ - only)" >&2
        exit 2
    fi
    if [[ "$spec" == *=* ]]; then
        sans=${spec#*=}
    else
        sans="DNS:$name,DNS:localhost,IP:127.0.0.1"
    fi
    cat >"$work/$name.ext" <<EOF
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=$sans
subjectKeyIdentifier=hash
authorityKeyIdentifier=keyid,issuer
EOF
    openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$out/$name.key" -out "$work/$name.csr" -subj "/CN=$name" 2>/dev/null
    openssl x509 -req -in "$work/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
        -set_serial "0x$(openssl rand -hex 16)" -days "$days" -extfile "$work/$name.ext" \
        -out "$out/$name.pem" 2>/dev/null
    chmod 600 "$out/$name.key"
    chmod 644 "$out/$name.pem"
    echo "issued $out/$name.pem (CN=$name, $sans)"
done
