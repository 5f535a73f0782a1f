#!/bin/sh
# Make a certificate authority and one certificate per marble role, for mutual TLS (see ../acl/README.md).
#
#   deploy/zenoh/tls/make-certs.sh DIR ROLE...
#   deploy/zenoh/tls/make-certs.sh /etc/marble/tls router plant axis0 axis1 axis2 supervisor perception operator
#
# Writes DIR/ca.pem + DIR/ca.key (made once, reused by later runs: add roles at any time) and, per role,
# DIR/ROLE.pem + DIR/ROLE.key. The certificate's common name is the role: the ACL (../acl/acl.json5) knows
# each node by it. Keys are EC P-256, PKCS#8, mode 600. Keep ca.key off the robot's hosts once the
# certificates are made; never commit any of these files.
#
# Environment:
#   MARBLE_CERT_SAN   subjectAltName of every certificate (default IP:127.0.0.1,DNS:localhost). Each peer
#                     dials the others at the addresses gossip announces, and checks the certificate it is
#                     shown against that address: list every address a node listens on, e.g.
#                     "IP:10.0.0.5,DNS:robot-a.local" (make one run per host for a per-host SAN).
#   MARBLE_CERT_DAYS  validity in days (default 365).
set -eu

if [ "$#" -lt 2 ]; then
    echo "usage: $0 DIR ROLE..." >&2
    exit 2
fi
dir=$1
shift
san=${MARBLE_CERT_SAN:-IP:127.0.0.1,DNS:localhost}
days=${MARBLE_CERT_DAYS:-365}
umask 077
mkdir -p "$dir"

if [ ! -f "$dir/ca.pem" ] || [ ! -f "$dir/ca.key" ]; then
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days "$days" \
        -subj "/CN=marble-ca" -keyout "$dir/ca.key" -out "$dir/ca.pem" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi

ext="$dir/.ext.$$"
trap 'rm -f "$ext" "$dir"/*.csr' EXIT
printf 'subjectAltName=%s\nbasicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n' \
    "$san" > "$ext"
for role in "$@"; do
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -subj "/CN=$role" \
        -keyout "$dir/$role.key" -out "$dir/$role.csr" 2>/dev/null
    # Each node's certificate serves both ends of its links (zenoh's listen_* and connect_* settings).
    openssl x509 -req -in "$dir/$role.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
        -days "$days" -extfile "$ext" -out "$dir/$role.pem" 2>/dev/null
    echo "$dir/$role.pem"
done
