#!/bin/sh
# demo.sh BUILD_DIR -- renders the demonstration scene (Figure 3: the glass
# block) and writes demo.exr and demo.png in the current folder.
set -eu
B=${1:-build}
"$B/tesserad" render scenes/fig3.json -o demo.exr --preview demo.png
echo "demo: wrote demo.exr and demo.png (a PNG preview, sRGB)"
