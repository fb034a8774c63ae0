#!/bin/sh
# make-certs.sh DIR NAME... : a private CA and one certificate per identity, for a couav deployment.
#
# Writes DIR/ca.pem (+ DIR/ca.key) and, for every NAME, DIR/NAME.pem and DIR/NAME.key: an
# EC P-256 key and a certificate signed by the CA whose common name is NAME (the identity Zenoh's
# ACL matches with cert_common_names) and whose subjectAltName covers localhost and 127.0.0.1 and
# NAME (so the router's certificate verifies when clients connect to tls/127.0.0.1:PORT).
# Existing files are kept (re-running adds missing identities). Keys are mode 600.
set -eu
if [ $# -lt 2 ]; then
    echo "usage: $0 DIR NAME [NAME...]" >&2
    exit 2
fi
dir=$1
shift
mkdir -p "$dir"
umask 077
days=${COUAV_CERT_DAYS:-825}
if [ ! -f "$dir/ca.pem" ]; then
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days "$days" \
        -subj "/CN=couav-ca" -keyout "$dir/ca.key" -out "$dir/ca.pem" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi
for name in "$@"; do
    case "$name" in
        *[!a-z0-9_-]*|"") echo "$0: '$name' is not an identity name ([a-z0-9_-]+)" >&2; exit 2 ;;
    esac
    [ -f "$dir/$name.pem" ] && continue
    ext="$dir/$name.ext"
    printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=DNS:localhost,DNS:%s,IP:127.0.0.1\n' "$name" > "$ext"
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$name" \
        -keyout "$dir/$name.key" -out "$dir/$name.csr" 2>/dev/null
    openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
        -days "$days" -extfile "$ext" -out "$dir/$name.pem" 2>/dev/null
    rm -f "$dir/$name.csr" "$ext"
done
chmod 644 "$dir"/*.pem
echo "certificates in $dir: ca.pem $(for n in "$@"; do printf '%s.pem ' "$n"; done)"
