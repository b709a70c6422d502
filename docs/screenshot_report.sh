#!/bin/sh
# Render a sweep's report.html in headless Chromium and save a PNG (the README's docs/report_html.png):
#   sh docs/screenshot_report.sh [reports/sweeps/paper/report.html] [docs/report_html.png]
# Needs Chromium (Debian: apt-get install chromium). The flags keep it off the network (the page needs none) and
# give plotly time to draw before the shot.
set -eu
page=${1:-reports/sweeps/paper/report.html}
out=${2:-docs/report_html.png}
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run --disable-background-networking \
  --disable-component-update --disable-sync --user-data-dir="$profile" --hide-scrollbars --window-size=1400,1700 \
  --virtual-time-budget=10000 --screenshot="$out" "file://$(realpath "$page")" 2>/dev/null
echo "wrote $out"
