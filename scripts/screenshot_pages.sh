#!/usr/bin/env bash
# Screenshot nfodd's HTML pages (a run report, a sweep page) in headless Chromium, to look at
# them as a reader does: scripts/screenshot_pages.sh OUT_DIR PAGE.html [PAGE.html ...]
#   e.g. ./nfodd run flying-height-1650 --out runs/fh1650
#        ./nfodd sweep flying-height-1650 --seeds 1-20 --out sweeps/fh1650
#        scripts/screenshot_pages.sh shots runs/fh1650/report/index.html sweeps/fh1650/index.html
# Writes OUT_DIR/<parent folder>-<page>.png, 1400 px wide (NFODD_SHOT_HEIGHT px tall, default
# 3000). Needs Chromium (Debian: apt-get install chromium).
set -euo pipefail
[[ $# -ge 2 ]] || { echo "usage: $0 OUT_DIR PAGE.html [PAGE.html ...]" >&2; exit 2; }
out=$1; shift
browser=$(command -v chromium || command -v chromium-browser || true)
[[ -n "$browser" ]] || { echo "screenshot_pages: no chromium (apt-get install chromium)" >&2; exit 2; }
mkdir -p "$out"
for page in "$@"; do
  [[ -f "$page" ]] || { echo "screenshot_pages: no such page: $page" >&2; exit 2; }
  abs=$(cd "$(dirname "$page")" && pwd)/$(basename "$page")
  name="$(basename "$(dirname "$abs")")-$(basename "$abs" .html).png"
  # --no-sandbox: root in a container has no user namespace for Chromium's sandbox
  "$browser" --headless --no-sandbox --disable-gpu --hide-scrollbars \
    --window-size="1400,${NFODD_SHOT_HEIGHT:-3000}" --screenshot="$out/$name" "file://$abs" \
    >/dev/null 2>&1 < /dev/null
  [[ -s "$out/$name" ]] || { echo "screenshot_pages: chromium wrote no $out/$name" >&2; exit 1; }
  echo "$out/$name"
done
