#!/usr/bin/env bash
# Renders a run's self-contained report.html with headless Chromium (Debian's `chromium`) into a
# PNG screenshot, and checks that the page shows pictures: the screenshot must not be blank and
# the page must hold inlined images only (no file it would have to fetch).
#   bash tests/report/screenshot.sh runs/ci/report.html runs/ci/report-screenshot.png
set -euo pipefail
html="$(realpath "$1")"
shot="$2"
grep -q '<img src="data:image/png;base64,' "$html" || { echo "$html: no inlined image" >&2; exit 1; }
if grep -o '<img src="[^"]*"' "$html" | grep -v 'src="data:' | grep -q .; then
    echo "$html: an image that is not inlined" >&2
    exit 1
fi
profile="$(mktemp -d)"
trap 'rm -rf "$profile"' EXIT
chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
    --disable-background-networking --disable-component-update --disable-sync \
    --user-data-dir="$profile" --hide-scrollbars --window-size=1280,4000 \
    --screenshot="$shot" "file://$html" 2>/dev/null
test -s "$shot"
# A blank page compresses to almost nothing; one with tables and charts does not.
size=$(stat -c %s "$shot")
[ "$size" -gt 50000 ] || { echo "$shot: $size bytes, the page looks blank" >&2; exit 1; }
echo "report.html rendered: $shot ($size bytes)"
