#!/bin/sh
# A certificate authority and one X.509 v3 certificate, key and password per role of a run.
#
#   deploy/make-certs.sh [-o DIR] [-n ROBOTS] [-d DAYS] [-f] [ADDRESS ...]
#
# Roles: router, world, recorder, robot-0 .. robot-(ROBOTS-1). Each certificate's common
# name is its role (the router's access control matches it); its subjectAltName holds
# localhost, 127.0.0.1 and every ADDRESS given (IP addresses or DNS names of the hosts that
# clients dial, i.e. the router's). Existing files are kept (run it again with a larger -n
# to add robots; -f makes every role's certificate anew, keeping the CA).
# Writes DIR/ca.crt (give it to every host), DIR/ca.key (keep it off the hosts),
# DIR/ROLE.{crt,key,password} and DIR/users.txt (the router's user:password dictionary).
set -eu

dir=deploy/certs
robots=3
days=825
force=0
usage() { sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-2}"; }
while [ $# -gt 0 ]; do
    case "$1" in
        -o) dir=$2; shift 2 ;;
        -n) robots=$2; shift 2 ;;
        -d) days=$2; shift 2 ;;
        -f) force=1; shift ;;
        -h|--help) usage 0 ;;
        --) shift; break ;;
        -*) echo "make-certs.sh: unknown option $1" >&2; usage ;;
        *) break ;;
    esac
done
case "$robots" in ''|*[!0-9]*) echo "make-certs.sh: -n needs a number, got '$robots'" >&2; exit 2 ;; esac
command -v openssl >/dev/null || { echo "make-certs.sh: openssl is not installed" >&2; exit 2; }

mkdir -p "$dir"
umask 077

# subjectAltName: localhost and loopback always, then the addresses given
alt="DNS.1 = localhost
IP.1 = 127.0.0.1"
n_dns=1; n_ip=1
for a in "$@"; do
    if printf '%s' "$a" | grep -Eq '^[0-9.]+$|:'; then
        n_ip=$((n_ip + 1)); alt="$alt
IP.$n_ip = $a"
    else
        n_dns=$((n_dns + 1)); alt="$alt
DNS.$n_dns = $a"
    fi
done

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

if [ ! -f "$dir/ca.crt" ] || [ ! -f "$dir/ca.key" ]; then
    key "$dir/ca.key"
    cat > "$dir/ca.cnf" <<CACNF
[req]
prompt = no
distinguished_name = dn
x509_extensions = v3_ca
[dn]
CN = swarm-map CA
[v3_ca]
basicConstraints = critical, CA:TRUE
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
CACNF
    openssl req -x509 -new -key "$dir/ca.key" -sha256 -days "$days" -config "$dir/ca.cnf" \
        -out "$dir/ca.crt"
    rm -f "$dir/ca.cnf"
    echo "make-certs.sh: new CA $dir/ca.crt"
fi

roles="router world recorder"
k=0
while [ "$k" -lt "$robots" ]; do roles="$roles robot-$k"; k=$((k + 1)); done

for role in $roles; do
    if [ "$force" = 0 ] && [ -f "$dir/$role.crt" ] && [ -f "$dir/$role.key" ]; then
        continue
    fi
    key "$dir/$role.key"
    cat > "$dir/$role.ext" <<EXT
[v3_leaf]
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature, keyEncipherment
extendedKeyUsage = serverAuth, clientAuth
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid, issuer
subjectAltName = @alt
[alt]
$alt
EXT
    openssl req -new -key "$dir/$role.key" -subj "/CN=$role" -out "$dir/$role.csr"
    openssl x509 -req -in "$dir/$role.csr" -CA "$dir/ca.crt" -CAkey "$dir/ca.key" \
        -CAcreateserial -sha256 -days "$days" -extfile "$dir/$role.ext" -extensions v3_leaf \
        -out "$dir/$role.crt" 2>/dev/null
    rm -f "$dir/$role.csr" "$dir/$role.ext"
    [ -f "$dir/$role.password" ] || openssl rand -hex 16 > "$dir/$role.password"
    echo "make-certs.sh: $dir/$role.crt (CN=$role)"
done

# the router's dictionary: one user:password line per role that connects to it
: > "$dir/users.txt"
for f in "$dir"/*.password; do
    role=$(basename "$f" .password)
    [ "$role" = router ] && continue
    printf '%s:%s\n' "$role" "$(cat "$f")" >> "$dir/users.txt"
done
chmod 644 "$dir/ca.crt" "$dir"/*.crt
