#!/bin/sh
# run.sh BUILD_DIR -- `make bench`: Tessera against POV-Ray 3.7, the Embree
# probe, scaling, the daemon and EXR encoding; see docs/BENCH.md.
#
# The full run installs POV-Ray (Debian `povray`) when it is missing and
# rewrites the results section of docs/BENCH.md (BENCH_DOC=0: leave it).
# BENCH_POVRAY=none runs without POV-Ray (as on a machine without it).
# BENCH_QUICK=1 runs a small subset in well under a minute; `make check`
# runs it once so the benchmark cannot rot. It never installs anything: it
# renders a tiny POV-Ray frame when povray is there, and reports POV-Ray as
# skipped when it is not. Results: BUILD_DIR/bench/results.{md,json}.
set -eu
B=${1:-build}
QUICK=${BENCH_QUICK:-0}

for p in tesserad tessera mkmesh bench-probe bench-tmsh2pov; do
    if [ ! -x "$B/$p" ]; then
        echo "bench: $B/$p is missing (make bench builds it)" >&2
        exit 1
    fi
done

if [ "$QUICK" = 1 ]; then
    exec /usr/bin/python3 bench/bench.py --build "$B" --quick
fi
[ "${BENCH_POVRAY:-}" = none ] || sh tools/deps.sh povray
if [ "${BENCH_DOC:-1}" = 1 ]; then
    exec /usr/bin/python3 bench/bench.py --build "$B" --doc docs/BENCH.md
fi
exec /usr/bin/python3 bench/bench.py --build "$B"
