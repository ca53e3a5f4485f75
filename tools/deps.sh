#!/bin/sh
# deps.sh -- installs the Debian packages Tessera needs, when any is missing.
#
# Idempotent and quick when everything is there (one dpkg-query). Installs
# with apt-get as root, or through sudo. Extra package names given as
# arguments are added to the list (bench/run.sh asks for povray this way).
set -eu

PKGS="gcc make libc6-dev pkg-config libembree-dev libopenexr-dev openexr
libjansson-dev libpng-dev zlib1g-dev libmodbus-dev libsystemd-dev libsqlite3-dev
python3 mbpoll python3-pymodbus python3-serial-asyncio systemd valgrind sqlite3
munge libmunge-dev libssl-dev openssl"
PKGS="$PKGS $*"

missing=""
for p in $PKGS; do
    s=$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null || true)
    case "$s" in
        *"install ok installed"*) ;;
        *) missing="$missing $p" ;;
    esac
done
[ -z "$missing" ] && exit 0

echo "deps: installing:$missing"
if [ "$(id -u)" -eq 0 ]; then
    SUDO=""
elif command -v sudo >/dev/null 2>&1; then
    SUDO="sudo"
else
    echo "deps: missing packages:$missing" >&2
    echo "deps: run this script as root, or install sudo" >&2
    exit 1
fi
export DEBIAN_FRONTEND=noninteractive
# A fresh machine has no package lists yet: apt-get finds nothing before this.
$SUDO apt-get update -qq
# shellcheck disable=SC2086
$SUDO apt-get install -y -qq --no-install-recommends $missing
