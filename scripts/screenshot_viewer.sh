#!/usr/bin/env bash
# Screenshot of the rerun viewer on the demo recording, headless: Xvfb + software rendering
# (Mesa llvmpipe). Needs Debian's xvfb, xdotool and mesa-vulkan-drivers:
#   apt-get install -y xvfb xdotool mesa-vulkan-drivers
# Usage: bash scripts/screenshot_viewer.sh [recording.rrd] [out.png]
set -euo pipefail
cd "$(dirname "$0")/.."
rrd=${1:-}
out=${2:-docs/viewer.png}
if [ -z "$rrd" ]; then
  tmp=$(mktemp -d)
  omnisfm -q demo --quick --out "$tmp/demo" > /dev/null
  rrd="$tmp/demo/demo.rrd"
fi
display=:97
Xvfb "$display" -screen 0 1600x1000x24 > /dev/null 2>&1 &
xvfb=$!
trap 'kill $xvfb 2> /dev/null || true' EXIT
sleep 2
rerun analytics disable > /dev/null 2>&1 || true
DISPLAY=$display rerun "$rrd" --window-size 1600x1000 --screenshot-to "$out" > /dev/null 2>&1 &
viewer=$!
for _ in 1 2 3 4 5 6; do   # keep the pointer off the views once the window exists (no hover tooltip)
  sleep 1
  DISPLAY=$display xdotool mousemove 1599 999 > /dev/null 2>&1 || true
done
wait $viewer
echo "wrote $out"
