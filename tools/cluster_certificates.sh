#!/bin/sh
# Certificates for a dask cluster on TLS (docs/cluster.md): a private certificate
# authority (CA) and one key + certificate signed by it, shared by the scheduler,
# the workers and the client (pareto / reproduce).
#
#   tools/cluster_certificates.sh DIR [HOST_OR_IP ...]
#
# writes DIR/ca.pem (the CA's certificate: give it to every machine), DIR/ca.key
# (the CA's key: keep it off the cluster), DIR/node.pem and DIR/node.key (the
# cluster's certificate and key, valid for the names given, default 127.0.0.1 and
# localhost). Valid 365 days (DAYS=N to change). Needs openssl.
set -eu
dir=${1:?usage: cluster_certificates.sh DIR [HOST_OR_IP ...]}
shift
[ $# -gt 0 ] || set -- 127.0.0.1 localhost
days=${DAYS:-365}
names=""
for name in "$@"; do
    case $name in
        *[!0-9.]*) entry="DNS:$name" ;;
        *) entry="IP:$name" ;;
    esac
    names="${names:+$names,}$entry"
done
mkdir -p "$dir"
umask 077  # the keys readable by their owner only
openssl req -x509 -newkey rsa:2048 -nodes -days "$days" -subj "/CN=drake-constrained CA" \
    -keyout "$dir/ca.key" -out "$dir/ca.pem" 2>/dev/null
openssl req -newkey rsa:2048 -nodes -subj "/CN=drake-constrained cluster" \
    -keyout "$dir/node.key" -out "$dir/node.csr" 2>/dev/null
printf 'subjectAltName=%s\n' "$names" > "$dir/node.ext"
openssl x509 -req -in "$dir/node.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" \
    -CAcreateserial -days "$days" -extfile "$dir/node.ext" -out "$dir/node.pem" 2>/dev/null
rm -f "$dir/node.csr" "$dir/node.ext" "$dir/ca.srl"
chmod 644 "$dir/ca.pem" "$dir/node.pem"
echo "wrote $dir/ca.pem, $dir/node.pem, $dir/node.key (for $names); keep $dir/ca.key apart"
