#!/bin/sh
# auth.sh -- who a TCP client is (PROTOCOL.md 2, 5.2, 9.1), with the real
# parts: a private munged with a key made here, a CA and a server
# certificate made with the openssl CLI, tokens made with `tesserad token
# create`, and the C client talking munge, tokens and TLS to the daemon.
#
# The default config refuses an unauthenticated TCP client (exit 77, with
# what the server accepts), and an old client with "version 4 is needed";
# munge and token clients are identified as their users (whoami --json,
# HELLO_OK); replayed, expired, foreign-payload and undecodable munge
# credentials are refused, munged down is said, a munged that never
# answers costs one stall; wrong, revoked and open-to-others tokens are
# refused, a token never goes over plain TCP and never reaches the log,
# the users file stays readable by a daemon of another user; plain TSRP on the TLS port gets a plain AUTH,
# TLS to a plain port is said; a stalled TLS handshake is closed within
# the handshake timeout while the daemon goes on serving; a wrong CA or
# pin sends nothing; a reload takes a new certificate; anonymous clients
# cannot touch an authenticated user's job; auth = none on a non-loopback
# listener is a config error naming file:line. Cases that need another
# Unix user run as root (useradd) and are skipped otherwise.
. tests/lib.sh
TESSERA="$B/tessera"
TESSERA_ABS=$(cd "$(dirname "$TESSERA")" && pwd)/tessera
TESSERAD_ABS=$(cd "$(dirname "$TESSERAD")" && pwd)/tesserad
AC="python3 tests/it/authcheck.py"

skip() { echo "auth: SKIP: $*"; }

# stops the daemon and checks that it stopped cleanly, sanitizers quiet
stop_checked() {
    stop_daemon
    check "daemon $1 stops cleanly" [ "$D_STATUS" -eq 0 ]
    check "daemon $1: no sanitizer report" sh -c \
        "! grep -Eq 'AddressSanitizer|LeakSanitizer|runtime error' '$D_LOG'"
}

for tool in munged munge unmunge openssl; do
    if ! command -v "$tool" >/dev/null 2>&1; then
        skip "$tool is not installed (tools/deps.sh installs munge and openssl)"
        finish auth
        exit 0
    fi
done

# --- munged, private: its own key, socket and files -------------------------
M=$T_TMP/munge
mkdir -p "$M"
M_PID=
X_USER=
cleanup() {
    [ -n "$D_PID" ] && kill -9 "$D_PID" 2>/dev/null
    [ -n "$M_PID" ] && kill "$M_PID" 2>/dev/null
    [ -n "$X_USER" ] && userdel -r "$X_USER" >/dev/null 2>&1
    rm -rf "$T_TMP"
}
trap cleanup EXIT
# a 1024-byte key; munged refuses one readable by group or others
dd if=/dev/urandom of="$M/key" bs=1 count=1024 2>/dev/null
chmod 600 "$M/key"
# -f: $T_TMP's parents need not be o+x (mktemp -d makes 0700 folders);
# without -F it forks, answers once its socket is there, and logs to a file
start_munged() {
    munged -f --key-file="$M/key" --socket="$M/sock" --pid-file="$M/pid" \
        --log-file="$M/log" --seed-file="$M/seed" 2>>"$M/err"
    wait_until 400 test -S "$M/sock" && M_PID=$(cat "$M/pid")
}
if ! start_munged; then
    fail "munged starts"; sed 's/^/    /' "$M/err" "$M/log" >&2
    finish auth
    exit 1
fi
TESSERA_MUNGE_SOCKET=$M/sock
export TESSERA_MUNGE_SOCKET
check "munged works from the command line" sh -c \
    "munge -S '$M/sock' -s tessera | unmunge -S '$M/sock' | grep -q 'Success'"

# --- a CA, a server certificate for 127.0.0.1 and localhost, another CA ----
C=$T_TMP/tls
mkdir -p "$C"
(
    cd "$C" &&
    openssl req -x509 -newkey rsa:2048 -nodes -keyout ca.key -out ca.crt -days 2 \
        -subj "/CN=Tessera test CA" -addext basicConstraints=critical,CA:TRUE \
        -addext keyUsage=critical,keyCertSign,cRLSign &&
    openssl req -x509 -newkey rsa:2048 -nodes -keyout srv.key -out srv.crt -days 2 \
        -subj "/CN=localhost" -CA ca.crt -CAkey ca.key \
        -addext "subjectAltName=DNS:localhost,IP:127.0.0.1" \
        -addext basicConstraints=critical,CA:FALSE -addext extendedKeyUsage=serverAuth &&
    openssl req -x509 -newkey rsa:2048 -nodes -keyout other.key -out other.crt -days 2 \
        -subj "/CN=Another CA" &&
    openssl req -x509 -newkey rsa:2048 -nodes -keyout srv2.key -out srv2.crt -days 2 \
        -subj "/CN=localhost" -CA other.crt -CAkey other.key \
        -addext "subjectAltName=IP:127.0.0.1" -addext extendedKeyUsage=serverAuth
) >"$T_TMP/openssl.log" 2>&1
check "openssl made the CA and the certificates" openssl verify -CAfile "$C/ca.crt" "$C/srv.crt"
PIN=sha256:$(openssl x509 -in "$C/srv.crt" -noout -fingerprint -sha256 | sed 's/.*=//')

# --- tokens -------------------------------------------------------------------
U=$T_TMP/users
"$TESSERAD" token create alice --users-file "$U" >"$T_TMP/alice.tok" 2>"$T_TMP/tok.err"
check "token create prints one token" grep -Eqx 'tsr_[A-Za-z0-9_-]{43}' "$T_TMP/alice.tok"
"$TESSERAD" token create bob --admin --users-file "$U" >"$T_TMP/bob.tok" 2>/dev/null
chmod 600 "$T_TMP/alice.tok" "$T_TMP/bob.tok"
check "the users file is 0600" sh -c "[ \"\$(stat -c %a '$U')\" = 600 ]"
check "the users file holds no token" sh -c \
    "! grep -qF \"\$(cat '$T_TMP/alice.tok')\" '$U' && ! grep -q tsr_ '$U'"
check "token list: names and roles, no hash" sh -c "
    '$TESSERAD' token list --users-file '$U' >'$T_TMP/list' &&
    grep -Eq '^alice +user ' '$T_TMP/list' && grep -Eq '^bob +admin ' '$T_TMP/list' &&
    ! grep -Eq '[0-9a-f]{64}' '$T_TMP/list'"
check_fails "token create of an existing name: refused without --force" 73 \
    "alice has a token already; --force replaces it" \
    "$TESSERAD" token create alice --users-file "$U"
check_fails "token create anonymous: not a token name" 64 "not a token user name" \
    "$TESSERAD" token create anonymous --users-file "$U"
check_fails "token revoke of nobody" 67 "nobody has no token" \
    "$TESSERAD" token revoke nobody --users-file "$U"
# as root, for a daemon that runs as another user (systemd's DynamicUser):
# a new users file takes its folder's owner, a rewrite keeps the file's
if [ "$(id -u)" -eq 0 ]; then
    mkdir "$T_TMP/dyn"
    chown nobody "$T_TMP/dyn"
    "$TESSERAD" token create carol --users-file "$T_TMP/dyn/users" >/dev/null 2>&1
    "$TESSERAD" token create dave --users-file "$T_TMP/dyn/users" >/dev/null 2>&1
    check "a users file made by root belongs to its folder's owner, mode 0600" sh -c \
        "[ \"\$(stat -c '%U %a' '$T_TMP/dyn/users')\" = 'nobody 600' ]"
    check "... and that user reads it" sh -c "chmod 711 '$T_TMP'; runuser -u nobody -- \
        '$TESSERAD_ABS' token list --users-file '$T_TMP/dyn/users' | grep -q '^dave '; r=\$?;
        chmod 700 '$T_TMP'; exit \$r"
fi
printf 'tsr_%s\n' "AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA" >"$T_TMP/wrong.tok"
chmod 600 "$T_TMP/wrong.tok"

# $JF FILE KEY: a member of the JSON object in FILE (also inside sh -c)
JF="python3 $PWD/tests/it/authcheck.py field"

# --- config errors --------------------------------------------------------------
printf 'listen = 0.0.0.0:0\nspool = %s\nauth = munge, none\n' "$T_TMP/sp0" >"$T_TMP/anon.conf"
check_fails "auth = none with a non-loopback listen: file:line" 64 \
    "anon.conf:3: auth: none \(anonymous clients\) is allowed only with a loopback listen address, and listen is '0.0.0.0:0' \(line 1\)" \
    timeout 20 "$TESSERAD" --config "$T_TMP/anon.conf"
check_fails "... and as flags" 64 "auth: none .* listen is '0.0.0.0:0'" \
    timeout 20 "$TESSERAD" --auth none --listen 0.0.0.0:0 --spool "$T_TMP/sp0"
printf 'tls_cert = %s\n' "$C/srv.crt" >"$T_TMP/half.conf"
check_fails "tls_cert without tls_key" 64 "half.conf:1: tls_cert is set but tls_key is not" \
    timeout 20 "$TESSERAD" --config "$T_TMP/half.conf"
check_fails "an unknown auth method" 64 "auth: unknown method 'kerberos'" \
    timeout 20 "$TESSERAD" --auth kerberos --print-config
check_fails "a tls_key that is no key" 64 "tls_key .*srv.crt" \
    timeout 20 "$TESSERAD" --listen 127.0.0.1:0 --socket "" --spool "$T_TMP/sp0" \
    --tls-cert "$C/srv.crt" --tls-key "$C/srv.crt"

# --- A: the default config, plain TCP ------------------------------------------
printf 'users_file = %s\nmunge_socket = %s\n' "$U" "$M/sock" >"$T_TMP/a.conf"
D_AUTH=config start_daemon --config "$T_TMP/a.conf" || { fail "daemon A starts"; finish auth; exit 1; }
unset TESSERA_AUTH
A=$D_ADDR
check "the log says what TCP accepts" grep -q "tcp $A (auth munge, token)" "$D_LOG"
check_fails "default config: an anonymous TCP client is refused, exit 77" 77 \
    "this server requires authentication on TCP. It accepts munge \(tessera --auth munge\)" \
    "$TESSERA" --server "$A" --auth none list
check_fails "... also by default when this host has no munged" 77 \
    "requires authentication on TCP" \
    env TESSERA_MUNGE_SOCKET="$T_TMP/no-munged" "$TESSERA" --server "$A" whoami
$AC hello --server "$A" --versions 1-3 >"$T_TMP/res"
check "a version-3 HELLO on TCP: AUTH, fatal, version 4 needed" sh -c "
    [ \"\$($JF '$T_TMP/res' code)\" = AUTH ] && [ \"\$($JF '$T_TMP/res' fatal)\" = 1 ] &&
    $JF '$T_TMP/res' message | grep -q 'needs protocol version 4'"
check "munge: whoami --json is this user, by munge" sh -c "
    '$TESSERA' --server '$A' --json whoami >'$T_TMP/w' &&
    [ \"\$($JF '$T_TMP/w' user)\" = \"\$(id -un)\" ] &&
    [ \"\$($JF '$T_TMP/w' uid)\" = \"\$(id -u)\" ] &&
    [ \"\$($JF '$T_TMP/w' auth)\" = munge ] && [ \"\$($JF '$T_TMP/w' transport)\" = tcp ]"
check "-v says how the server knows us" sh -c \
    "'$TESSERA' --server '$A' -v list 2>&1 >/dev/null | grep -q 'the server knows us as .* by munge'"
# a credential minted for another uid is that uid's (root may: munge -U,
# which takes that uid to talk to munged: it must reach the socket)
if [ "$(id -u)" -eq 0 ]; then
    chmod 711 "$T_TMP"
    chmod 755 "$M"
    munge -S "$M/sock" -U 65534 -G 65534 -s tessera >"$T_TMP/cred.nobody"
    chmod 700 "$T_TMP"
    $AC hello --server "$A" --method 1 --creds-file "$T_TMP/cred.nobody" >"$T_TMP/res"
    check "munge: HELLO_OK names the credential's uid" sh -c "
        [ \"\$($JF '$T_TMP/res' uid)\" = 65534 ] && [ \"\$($JF '$T_TMP/res' auth)\" = munge ] &&
        [ \"\$($JF '$T_TMP/res' admin)\" = false ]"
else
    skip "not root: a credential for another uid (munge -U) is skipped"
fi
# replayed: the same credential on a second connection
munge -S "$M/sock" -s tessera >"$T_TMP/cred.once"
$AC hello --server "$A" --method 1 --creds-file "$T_TMP/cred.once" >"$T_TMP/out1"
$AC hello --server "$A" --method 1 --creds-file "$T_TMP/cred.once" >"$T_TMP/out2"
check "munge: a credential's first use is accepted" [ "$($JF "$T_TMP/out1" type)" = hello_ok ]
check "munge: its replay is refused (AUTH)" sh -c "
    [ \"\$($JF '$T_TMP/out2' code)\" = AUTH ] &&
    $JF '$T_TMP/out2' message | grep -q 'used before (replayed)'"
# expired: a one-second credential, sent once munged would call it expired
# -- probes made after it (each decoded once) say when that is
munge -S "$M/sock" -t 1 -s tessera >"$T_TMP/cred.ttl1"
mkdir -p "$T_TMP/probes"
i=0
while [ $i -lt 100 ]; do
    munge -S "$M/sock" -t 1 -s tessera >"$T_TMP/probes/$i"
    i=$((i + 1))
done
# a probe is made after cred.ttl1, so it expires with it or later; each
# is decoded once (a second decode would be a replay)
P_NEXT=0
expired_now() {
    [ $P_NEXT -lt 100 ] || return 1
    _p=$T_TMP/probes/$P_NEXT
    P_NEXT=$((P_NEXT + 1))
    unmunge -S "$M/sock" <"$_p" 2>&1 | grep -q 'Expired credential'
}
check "munged calls a one-second credential expired (waited for)" wait_until 100 expired_now
$AC hello --server "$A" --method 1 --creds-file "$T_TMP/cred.ttl1" >"$T_TMP/res"
check "munge: an expired credential is refused" sh -c "
    [ \"\$($JF '$T_TMP/res' code)\" = AUTH ] && $JF '$T_TMP/res' message | grep -q 'expired'"
munge -S "$M/sock" -s slurm-job-42 >"$T_TMP/cred.other"
$AC hello --server "$A" --method 1 --creds-file "$T_TMP/cred.other" >"$T_TMP/res"
check "munge: a credential of another service's payload is refused" sh -c "
    $JF '$T_TMP/res' message | grep -q 'not made for Tessera'"
$AC hello --server "$A" --method 1 --creds "MUNGE:bm90IGEgY3JlZGVudGlhbA==:" >"$T_TMP/res"
check "munge: garbage is an invalid credential" sh -c "
    [ \"\$($JF '$T_TMP/res' code)\" = AUTH ] && $JF '$T_TMP/res' message | grep -q 'invalid credential'"
$AC hello --server "$A" --method 2 --creds-file "$T_TMP/alice.tok" >"$T_TMP/res"
check "a token over plain TCP is refused: tokens need TLS" sh -c "
    [ \"\$($JF '$T_TMP/res' code)\" = AUTH ] &&
    $JF '$T_TMP/res' message | grep -q 'accepted only over TLS, and this server has no TLS'"
check_fails "the client never sends a token without TLS" 77 "a token is sent only over TLS" \
    env TESSERA_TOKEN_FILE="$T_TMP/alice.tok" "$TESSERA" --server "$A" --auth token whoami
$AC hello --server "$A" --method 1 --creds "" >"$T_TMP/res"
check "munge with no credential" sh -c "$JF '$T_TMP/res' message | grep -q 'carries no credential'"
$AC hello --server "$A" --method 1 --creds-hex 4d554e47450041423a >"$T_TMP/res"
check "munge: a credential with a NUL byte is not text" sh -c \
    "$JF '$T_TMP/res' message | grep -q 'credential is not text'"
$AC hello --server "$A" --method 65535 >"$T_TMP/res"
check "an unknown method: AUTH naming what is accepted" sh -c \
    "$JF '$T_TMP/res' message | grep -q 'unknown authentication method 65535. It accepts munge'"
$AC hello --server "$D_SOCK" --method 1 --creds-file "$T_TMP/cred.other" >"$T_TMP/res"
check "munge on the Unix socket: AUTH, the kernel says who you are" sh -c \
    "$JF '$T_TMP/res' message | grep -q 'on the Unix socket the kernel tells the server'"
$AC hello --server "$D_SOCK" --versions 1-3 >"$T_TMP/res"
check "a version-3 client on the Unix socket is its uid, as ever" sh -c \
    "[ \"\$($JF '$T_TMP/res' type)\" = hello_ok ] && [ \"\$($JF '$T_TMP/res' version)\" = 3 ]"
$AC hello --server "$A" --method 0 --creds "x" >"$T_TMP/res"
check "method 0 with credentials" sh -c "$JF '$T_TMP/res' message | grep -q 'takes no credentials'"
# munged down: a good credential, and nobody to decode it
munge -S "$M/sock" -s tessera >"$T_TMP/cred.late"
kill "$M_PID" && wait_until 400 sh -c "! kill -0 $M_PID"
M_PID=
rm -f "$M/sock"
$AC hello --server "$A" --method 1 --creds-file "$T_TMP/cred.late" >"$T_TMP/res"
check "munged down: AUTH says munged is not reachable" sh -c "
    [ \"\$($JF '$T_TMP/res' code)\" = AUTH ] &&
    $JF '$T_TMP/res' message | grep -q 'its munged is not reachable'"
check "... and the daemon logs it for its administrator" grep -q "munge: cannot reach munged" "$D_LOG"
check_fails "munged down: the client cannot make a credential (69)" 69 \
    "munge: cannot make a credential" "$TESSERA" --server "$A" --auth munge whoami
check "munged starts again" start_munged
# a munged that takes the request and never answers: libmunge gives up
# after about 10 s; the daemon then refuses munge at once for a while
# instead of stalling once per client
python3 -c 'import socket, sys, time
s = socket.socket(socket.AF_UNIX); s.bind(sys.argv[1]); s.listen(64); time.sleep(300)' \
    "$T_TMP/stall.sock" &
STALL_PID=$!
wait_until 400 test -S "$T_TMP/stall.sock"
printf 'users_file = %s\nmunge_socket = %s\n' "$U" "$T_TMP/stall.sock" >"$T_TMP/a.conf"
n=$(grep -c 'configuration reloaded' "$D_LOG")
kill -HUP "$D_PID"
check "reload to a munged that does not answer" wait_log "configuration reloaded" $((n + 1))
munge -S "$M/sock" -s tessera >"$T_TMP/cred.stall"
$AC hello --server "$A" --method 1 --creds-file "$T_TMP/cred.stall" >"$T_TMP/res"
check "a stalled munged: AUTH, not reachable" sh -c \
    "$JF '$T_TMP/res' message | grep -q 'its munged is not reachable'"
check "... the log says munge is refused for a while" grep -q "munge is refused for 30 s" "$D_LOG"
$AC hello --server "$A" --method 1 --creds-file "$T_TMP/cred.stall" >"$T_TMP/res"
check "... the next munge client is refused at once, told to try again" sh -c \
    "$JF '$T_TMP/res' message | grep -q 'did not answer a moment ago; try again in'"
kill "$STALL_PID"
printf 'users_file = %s\nmunge_socket = %s\n' "$U" "$M/sock" >"$T_TMP/a.conf"
n=$(grep -c 'configuration reloaded' "$D_LOG")
kill -HUP "$D_PID"
check "reload back to the real munged" wait_log "configuration reloaded" $((n + 1))
check "... which, another munged, is asked at once" sh -c "
    '$TESSERA' --server '$A' --json whoami >'$T_TMP/w' && [ \"\$($JF '$T_TMP/w' auth)\" = munge ]"
check "the daemon took no token into its log" sh -c "
    ! grep -qF \"\$(cat '$T_TMP/alice.tok')\" '$D_LOG' && ! grep -Eq 'tsr_[A-Za-z0-9_-]{20}' '$D_LOG'"
check "the daemon took no munge credential into its log" sh -c "! grep -q 'MUNGE:' '$D_LOG'"
stop_checked A

# --- B: TLS on TCP, tokens and munge ----------------------------------------------
cp "$C/srv.crt" "$T_TMP/cur.crt"
cp "$C/srv.key" "$T_TMP/cur.key"
printf 'users_file = %s\nmunge_socket = %s\ntls_cert = %s\ntls_key = %s\n' \
    "$U" "$M/sock" "$T_TMP/cur.crt" "$T_TMP/cur.key" >"$T_TMP/b.conf"
D_AUTH=config start_daemon --config "$T_TMP/b.conf" --handshake-timeout 2 ||
    { fail "daemon B starts"; finish auth; exit 1; }
unset TESSERA_AUTH
A=$D_ADDR
hellos() { grep -c 'hello as' "$D_LOG"; }
check "the log says TLS" grep -q "tcp $A (TLS, auth munge, token)" "$D_LOG"
TF=$T_TMP/alice.tok
check "token over TLS: whoami is alice, by token, not admin" sh -c "
    TESSERA_TOKEN_FILE='$TF' '$TESSERA' --server '$A' --ca '$C/ca.crt' --json whoami >'$T_TMP/w' &&
    [ \"\$($JF '$T_TMP/w' user)\" = alice ] && [ \"\$($JF '$T_TMP/w' auth)\" = token ] &&
    [ \"\$($JF '$T_TMP/w' admin)\" = false ] && [ \"\$($JF '$T_TMP/w' transport)\" = tls ]"
check "an --admin token is an admin" sh -c "
    TESSERA_TOKEN_FILE='$T_TMP/bob.tok' '$TESSERA' --server '$A' --ca '$C/ca.crt' --json whoami >'$T_TMP/w' &&
    [ \"\$($JF '$T_TMP/w' user)\" = bob ] && [ \"\$($JF '$T_TMP/w' admin)\" = true ]"
check "the pinned fingerprint is trusted, TESSERA_CA too" sh -c "
    TESSERA_TOKEN_FILE='$TF' TESSERA_CA='$PIN' '$TESSERA' --server '$A' -q whoami"
check "localhost is a name in the certificate" sh -c "
    TESSERA_TOKEN_FILE='$TF' '$TESSERA' --server localhost:${A##*:} --ca '$C/ca.crt' -q whoami"
check "munge over TLS" sh -c "
    '$TESSERA' --server '$A' --ca '$C/ca.crt' --auth munge --json whoami >'$T_TMP/w' &&
    [ \"\$($JF '$T_TMP/w' auth)\" = munge ] && [ \"\$($JF '$T_TMP/w' transport)\" = tls ]"
# a job over TLS: scene and mesh up, tiles back, the same bits as the one-shot
check "mkmesh" "$B/mkmesh" -n 20000 -o "$T_TMP/m"
"$TESSERAD" render "$T_TMP/m.json" -o "$T_TMP/m-ref.exr" -q --width 160 --height 90
check "a job with a mesh over TLS renders as the one-shot does" sh -c "
    TESSERA_TOKEN_FILE='$TF' '$TESSERA' --server '$A' --ca '$C/ca.crt' -q submit \
        '$T_TMP/m.json' -o '$T_TMP/m.exr' --width 160 --height 90 &&
    '$EXRCHECK' same '$T_TMP/m.exr' '$T_TMP/m-ref.exr'"
check "... and fetch gets it again" sh -c "
    TESSERA_TOKEN_FILE='$TF' '$TESSERA' --server '$A' --ca '$C/ca.crt' -q fetch 1 \
        -o '$T_TMP/m2.exr' && '$EXRCHECK' same '$T_TMP/m2.exr' '$T_TMP/m-ref.exr'"
check_fails "a wrong token: 77" 77 "token refused: it is no token of this server" \
    env TESSERA_TOKEN_FILE="$T_TMP/wrong.tok" "$TESSERA" --server "$A" --ca "$C/ca.crt" -v whoami
cp "$T_TMP/err" "$T_TMP/wrong.err"
check "... and even with -v the client shows no token" sh -c "! grep -Eq 'tsr_[A-Za-z0-9_-]{20}' '$T_TMP/wrong.err'"
cp "$TF" "$T_TMP/open.tok"
chmod 644 "$T_TMP/open.tok"
n0=$(grep -c 'connected' "$D_LOG")
check_fails "a token file open to others: refused by the client, 77" 77 \
    "open to group or others \(mode 0644\): refused" \
    env TESSERA_TOKEN_FILE="$T_TMP/open.tok" "$TESSERA" --server "$A" --ca "$C/ca.crt" whoami
check "... before connecting" [ "$(grep -c 'connected' "$D_LOG")" -eq "$n0" ]
check_fails "no token file: 66, says where it looks" 66 "token file .*nothing.tok" \
    env TESSERA_TOKEN_FILE="$T_TMP/nothing.tok" "$TESSERA" --server "$A" --ca "$C/ca.crt" \
    --auth token whoami
# revoked while the daemon runs: no reload, no signal
check "alice's token works before the revoke" sh -c "
    TESSERA_TOKEN_FILE='$TF' '$TESSERA' --server '$A' --ca '$C/ca.crt' -q whoami"
"$TESSERAD" token revoke alice --users-file "$U" 2>/dev/null
check_fails "a revoked token is refused at once, without a reload" 77 \
    "token refused: it is no token of this server \(wrong, or revoked\)" \
    env TESSERA_TOKEN_FILE="$TF" "$TESSERA" --server "$A" --ca "$C/ca.crt" whoami
check "the daemon read the users file again" grep -q "users_file $U: 1 token user$" "$D_LOG"
"$TESSERAD" token create alice --users-file "$U" >"$T_TMP/alice2.tok" 2>/dev/null
chmod 600 "$T_TMP/alice2.tok"
check "a new token for alice works at once" sh -c "
    TESSERA_TOKEN_FILE='$T_TMP/alice2.tok' '$TESSERA' --server '$A' --ca '$C/ca.crt' -q whoami"
# a token is its user's: alice cannot cancel bob's job, bob can
hold_queue
BJOB=$(TESSERA_TOKEN_FILE="$T_TMP/bob.tok" "$TESSERA" --server "$A" --ca "$C/ca.crt" \
    submit scenes/tiny.json --detach 2>/dev/null)
check "bob's job is accepted" [ -n "$BJOB" ]
check_fails "alice's token cannot cancel bob's job" 77 "job $BJOB belongs to bob" \
    env TESSERA_TOKEN_FILE="$T_TMP/alice2.tok" "$TESSERA" --server "$A" --ca "$C/ca.crt" \
    cancel "$BJOB"
check "bob's token can" env TESSERA_TOKEN_FILE="$T_TMP/bob.tok" "$TESSERA" --server "$A" \
    --ca "$C/ca.crt" -q cancel "$BJOB"
release_queue
# the server's certificate must pass before anything is sent
n0=$(hellos)
check_fails "--ca with another CA: 77, nothing sent" 77 \
    "certificate is not trusted: .*nothing was sent to it" \
    env TESSERA_TOKEN_FILE="$T_TMP/alice2.tok" "$TESSERA" --server "$A" --ca "$C/other.crt" whoami
check_fails "a wrong pin: 77, nothing sent" 77 "not the one --ca pins; nothing was sent" \
    env TESSERA_TOKEN_FILE="$T_TMP/alice2.tok" "$TESSERA" --server "$A" \
    --ca "sha256:$(printf '%064d' 0)" whoami
check_fails "a malformed pin is a usage error" 64 "expected sha256: and 64 hex digits" \
    "$TESSERA" --server "$A" --ca "sha256:abc" whoami
check "... no HELLO reached the daemon from them" [ "$(hellos)" -eq "$n0" ]
# plain TSRP on the TLS port: a plain AUTH, exit 77
check_fails "a client without TLS on the TLS port: 77, told to use --tls" 77 \
    "this port speaks TLS: connect with tessera --tls" \
    "$TESSERA" --server "$A" --auth munge whoami
$AC hello --server "$A" --method 1 >"$T_TMP/res"
check "... a plain ERROR AUTH, fatal, tag 0" sh -c "
    [ \"\$($JF '$T_TMP/res' code)\" = AUTH ] && [ \"\$($JF '$T_TMP/res' fatal)\" = 1 ] &&
    [ \"\$($JF '$T_TMP/res' tag)\" = 0 ]"
# raw HELLOs inside TLS (Python's ssl, the same CA)
$AC hello --server "$A" --tls "$C/ca.crt" --method 2 --creds-file "$T_TMP/alice2.tok" >"$T_TMP/res"
check "a raw HELLO_OK over TLS names the token's user" sh -c "
    [ \"\$($JF '$T_TMP/res' user)\" = alice ] && [ \"\$($JF '$T_TMP/res' auth)\" = token ] &&
    [ \"\$($JF '$T_TMP/res' uid)\" = -1 ]"
$AC hello --server "$A" --tls "$C/ca.crt" --method 2 >"$T_TMP/res"
check "a token HELLO without a token" sh -c "$JF '$T_TMP/res' message | grep -q 'carries no token'"
$AC hello --server "$A" --tls "$C/ca.crt" --method 2 --creds "Bearer abc" >"$T_TMP/res"
check "something that is no Tessera token" sh -c \
    "$JF '$T_TMP/res' message | grep -q 'not a Tessera token'"
$AC hello --server "$A" --tls "$C/ca.crt" --method 2 \
    --creds "tsr_$(head -c 1020 /dev/zero | tr '\\0' A)" >"$T_TMP/res"
check "a 1024-byte token is just a wrong one" sh -c \
    "$JF '$T_TMP/res' message | grep -q 'no token of this server'"
$AC hello --server "$A" --tls "$C/ca.crt" --versions 1-3 >"$T_TMP/res"
check "a version-3 HELLO over TLS: version 4 needed" sh -c \
    "$JF '$T_TMP/res' message | grep -q 'needs protocol version 4'"
$AC stall --server "$A" --send 474554202f20485454502f312e310d0a0d0a >"$T_TMP/res"
check "neither TLS nor TSRP: closed, nothing said" sh -c "
    [ \"\$($JF '$T_TMP/res' got)\" = '' ] && [ \"\$($JF '$T_TMP/res' closed_after)\" != None ]"
# stalled handshakes: nothing at all, and half a ClientHello (a record
# header announcing 512 bytes, 20 of them sent); each is closed by the
# handshake timeout (2 s here), and the daemon serves meanwhile
$AC stall --server "$A" --guard 30 >"$T_TMP/st1" &
s1=$!
$AC stall --server "$A" --guard 30 --send 160301020001000200$(printf '%040d' 0) >"$T_TMP/st2" &
s2=$!
check "while two handshakes stall, the daemon serves" sh -c "
    '$TESSERA' --server '$A' --ca '$C/ca.crt' --auth munge -q whoami"
wait $s1; r1=$?
wait $s2; r2=$?
check "a silent connection is closed by the handshake timeout" [ "$r1" -eq 0 ]
check "half a ClientHello is closed by the handshake timeout" [ "$r2" -eq 0 ]
check "the log says why" wait_log "connection closed: no TLS handshake in time" 2
check "the daemon still serves after them" sh -c "
    '$TESSERA' --server '$A' --ca '$C/ca.crt' --auth munge -q whoami"
# a reload reads tls_cert and tls_key again: another CA's certificate
cp "$C/srv2.crt" "$T_TMP/cur.crt"
cp "$C/srv2.key" "$T_TMP/cur.key"
n=$(grep -c 'configuration reloaded' "$D_LOG")
kill -HUP "$D_PID"
check "reload" wait_log "configuration reloaded" $((n + 1))
check "after the reload the new certificate is served" sh -c "
    '$TESSERA' --server '$A' --ca '$C/other.crt' --auth munge -q whoami"
check_fails "... and the old CA no longer passes" 77 "not trusted" \
    "$TESSERA" --server "$A" --ca "$C/ca.crt" --auth munge whoami
check_fails "a certificate that does not name the host: 77" 77 \
    "certificate is not for this address" \
    "$TESSERA" --server "localhost:${A##*:}" --ca "$C/other.crt" --auth munge whoami
printf 'not a key\n' >"$T_TMP/cur.key"
kill -HUP "$D_PID"
check "a reload with a broken key is refused, the running TLS kept" \
    wait_log "reload failed, keeping the running configuration: tls_key" 1
check "... and still serves TLS" sh -c "
    '$TESSERA' --server '$A' --ca '$C/other.crt' --auth munge -q whoami"
# the Unix socket in place of loopback TCP, unless --tcp
check "a loopback address goes to this host's Unix socket" sh -c "
    TESSERA_SOCKET='$D_SOCK' '$TESSERA' --server '$A' -v --json whoami >'$T_TMP/w' 2>'$T_TMP/v' &&
    [ \"\$($JF '$T_TMP/w' auth)\" = unix ] && grep -q 'using the Unix socket' '$T_TMP/v'"
check_fails "... --tcp keeps TCP (here without TLS: refused)" 77 "this port speaks TLS" \
    env TESSERA_SOCKET="$D_SOCK" "$TESSERA" --server "$A" --tcp --auth munge whoami
check "the daemon took no token into its log" sh -c "
    for t in '$T_TMP/alice.tok' '$T_TMP/alice2.tok' '$T_TMP/bob.tok' '$T_TMP/wrong.tok'; do
        ! grep -qF \"\$(cat \$t)\" '$D_LOG' || exit 1; done; ! grep -Eq 'tsr_[A-Za-z0-9_-]{20}' '$D_LOG'"
stop_checked B

# --- C: anonymous clients beside authenticated ones (loopback) ----------------------
printf 'users_file = %s\nmunge_socket = %s\nauth = munge, none\n' "$U" "$M/sock" >"$T_TMP/c.conf"
D_AUTH=config start_daemon --config "$T_TMP/c.conf" --threads 1 ||
    { fail "daemon C starts"; finish auth; exit 1; }
unset TESSERA_AUTH
A=$D_ADDR
check "auth none: anonymous whoami" sh -c "
    '$TESSERA' --server '$A' --auth none --json whoami >'$T_TMP/w' &&
    [ \"\$($JF '$T_TMP/w' user)\" = anonymous ] && [ \"\$($JF '$T_TMP/w' uid)\" = -1 ] &&
    [ \"\$($JF '$T_TMP/w' auth)\" = none ]"
hold_queue
JOB=$("$TESSERA" --server "$A" --auth munge submit scenes/tiny.json --detach 2>/dev/null)
check "a munge user's job is accepted" [ -n "$JOB" ]
check_fails "anonymous cannot cancel an authenticated user's job" 77 "belongs to $(id -un)" \
    "$TESSERA" --server "$A" --auth none cancel "$JOB"
check_fails "... nor change its priority" 77 "belongs to $(id -un)" \
    "$TESSERA" --server "$A" --auth none priority "$JOB" 5
ANON=$("$TESSERA" --server "$A" --auth none submit scenes/tiny.json --detach 2>/dev/null)
check "an anonymous job is accepted" [ -n "$ANON" ]
check "another anonymous client may cancel the anonymous job" \
    "$TESSERA" --server "$A" --auth none -q cancel "$ANON"
check "the munge user cancels their own job" "$TESSERA" --server "$A" --auth munge -q cancel "$JOB"
release_queue

# another Unix user: root makes one
if [ "$(id -u)" -eq 0 ] && command -v useradd >/dev/null 2>&1; then
    X_USER=tsrx$$
    if useradd -M -N -s /bin/sh "$X_USER" 2>/dev/null; then
        XUID=$(id -u "$X_USER")
        chmod 711 "$T_TMP"          # the user reaches munged's socket, nothing else
        chmod 755 "$M"
        chmod 777 "$M/sock"
        check "another user, through munge, is that user" sh -c "
            runuser -u '$X_USER' -- env TESSERA_MUNGE_SOCKET='$M/sock' HOME=/nonexistent \
                '$TESSERA_ABS' --server '$A' --auth munge --json whoami >'$T_TMP/w' &&
            [ \"\$($JF '$T_TMP/w' user)\" = '$X_USER' ] &&
            [ \"\$($JF '$T_TMP/w' uid)\" = '$XUID' ] && [ \"\$($JF '$T_TMP/w' admin)\" = false ]"
        hold_queue
        XJOB=$(runuser -u "$X_USER" -- env TESSERA_MUNGE_SOCKET="$M/sock" HOME=/nonexistent \
            "$TESSERA_ABS" --server "$A" --auth munge submit "$PWD/scenes/tiny.json" --detach 2>/dev/null)
        check "the other user's job is accepted" [ -n "$XJOB" ]
        check_fails "anonymous cannot cancel the other user's job" 77 "belongs to $X_USER" \
            "$TESSERA" --server "$A" --auth none cancel "$XJOB"
        check "root (an admin through munge) may" "$TESSERA" --server "$A" --auth munge -q \
            cancel "$XJOB"
        release_queue
        # a token file of another user is refused, whatever its mode
        cp "$T_TMP/bob.tok" "$T_TMP/x.tok"
        chown "$X_USER" "$T_TMP/x.tok"
        chmod 600 "$T_TMP/x.tok"
        check_fails "a token file that belongs to another user: refused, 77" 77 \
            "belongs to uid $XUID, not to you" \
            env TESSERA_TOKEN_FILE="$T_TMP/x.tok" "$TESSERA" --server "$A" --tls --auth token whoami
        chmod 700 "$T_TMP"
    else
        skip "useradd failed: the other-user cases"
        X_USER=
    fi
else
    skip "not root: the cases with another Unix user (useradd) are skipped"
fi
stop_checked C

finish auth
