#!/bin/sh
# demo.sh BUILD_DIR -- the demonstration: starts tesserad on a free loopback
# port and a Unix socket with a temporary spool, submits the Figure 3 scene
# (the glass block) through the tessera client over the socket, which
# writes demo.exr and the PNG preview demo.png in the current folder, then
# stops the daemon.
set -eu
B=${1:-build}
tmp=$(mktemp -d "${TMPDIR:-/tmp}/tessera-demo.XXXXXX")
pid=
cleanup() {
    [ -n "$pid" ] && kill "$pid" 2>/dev/null && wait "$pid" 2>/dev/null
    rm -rf "$tmp"
}
trap cleanup EXIT INT TERM

# the Unix socket only: the zero-setup path for a user on the daemon's
# host (the jobs are theirs by their uid; no TCP, so no authentication)
"$B/tesserad" --listen "" --socket "$tmp/tesserad.sock" \
    --spool "$tmp/spool" >"$tmp/out" 2>"$tmp/log" &
pid=$!
addr=
i=0
while [ -z "$addr" ] && [ $i -lt 100 ]; do
    sleep 0.05
    addr=$(sed -n 's/^tesserad: listening on \([^ ]*\).*/\1/p' "$tmp/out")
    i=$((i + 1))
done
if [ -z "$addr" ]; then
    echo "demo: tesserad did not start:" >&2
    cat "$tmp/log" >&2
    exit 1
fi
echo "demo: tesserad is listening on $addr (spool $tmp/spool)"
# a local user: the Unix socket, where the daemon knows who we are (TCP
# would need munge or a token: see the README)
"$B/tessera" --server "$tmp/tesserad.sock" submit scenes/fig3.json -o demo.exr \
    --preview demo.png --label demo
kill "$pid"
wait "$pid" 2>/dev/null || true
pid=
echo "demo: wrote demo.exr (tiled OpenEXR, half RGBA) and demo.png (sRGB preview)"
