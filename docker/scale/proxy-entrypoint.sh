#!/bin/sh
# The proxy image's entrypoint: fills the DNS server nginx asks for replica names (the first
# nameserver of /etc/resolv.conf: the compose network's DNS, or the cluster's) into the config
# rendered by docker/scale/render-proxy-config --resolver @NAMESERVER@, then runs nginx in the
# foreground, its errors on stderr.
set -eu
template="${AR3L_PROXY_CONF:-/etc/ar3l/nginx.conf.in}"
run=/tmp/ar3l-proxy
nameserver="$(awk '$1 == "nameserver" { print $2; exit }' /etc/resolv.conf)"
[ -n "$nameserver" ] || { echo "ar3l-proxy: no nameserver in /etc/resolv.conf" >&2; exit 1; }
case "$nameserver" in *:*) nameserver="[$nameserver]" ;; esac
mkdir -p "$run/body" "$run/proxy" "$run/fastcgi" "$run/uwsgi" "$run/scgi"
sed "s/@NAMESERVER@/$nameserver/" "$template" >"$run/nginx.conf"
exec nginx -e stderr -c "$run/nginx.conf" "$@"
