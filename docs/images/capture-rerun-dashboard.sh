#!/usr/bin/env bash
# How docs/images/rerun-dashboard.png was made: the real Rerun viewer (rerun-sdk 0.41) showing a real
# `make demo` recording, on a virtual screen, captured at the end of the flight.
#
#   sudo apt-get install xvfb mesa-vulkan-drivers libgl1-mesa-dri libegl1 libvulkan1 imagemagick xdotool libxkbcommon-x11-0
#   make demo SPEED=max          # writes runs/demo-<UTC>/flight.rrd when headless
#   docs/images/capture-rerun-dashboard.sh runs/demo-<UTC>/flight.rrd
#
# Xvfb needs the Composite extension: without it the viewer's transparent 32-bit window stays black.
# The viewer opens a file playing from t = 0; a click on the time panel's "Follow" button (at this
# screen size and viewer version) jumps to the end.
set -euo pipefail
RRD=${1:?usage: $0 FLIGHT.rrd [OUT.png]}
OUT=${2:-docs/images/rerun-dashboard.png}
DISP=${DISP:-:97}
PY=${PY:-.venv/bin/python}
RERUN_BIN=$("$PY" -c 'import os, rerun_cli; print(os.path.join(os.path.dirname(rerun_cli.__file__), "rerun"))')
mkdir -p "$(dirname "$OUT")"
Xvfb "$DISP" -screen 0 1600x1000x24 -nolisten tcp -extension Composite >/dev/null 2>&1 &
XVFB_PID=$!
VIEWER_PID=
trap 'kill $VIEWER_PID $XVFB_PID 2>/dev/null || true' EXIT
sleep 2
export DISPLAY=$DISP
XDG_RUNTIME_DIR=$(mktemp -d) WGPU_BACKEND=vulkan "$RERUN_BIN" "$RRD" >/dev/null 2>&1 &
VIEWER_PID=$!
sleep 20                          # load and first frames on the software renderer
xdotool mousemove 54 764 click 1  # the time panel's "Follow" button: jump to the end
sleep 1
xdotool mousemove 1599 999        # pointer away: no hover tooltips in the picture
sleep 6
import -window root "$OUT"
echo "wrote $OUT"
