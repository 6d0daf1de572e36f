#!/usr/bin/env bash
# Opens the demo's page (default out/demo/index.html) in headless Chromium:
# writes a screenshot next to it (screenshot.png) and prints what the
# browser's <video> element loaded (source, size, duration), or fails.
#
#   bash experiments/demo_screenshot.sh [out/demo/index.html]
#
# Needs chromium (Debian: apt-get install chromium). Not part of the tests.
set -euo pipefail
page=$(realpath "${1:-out/demo/index.html}")
dir=$(dirname "$page")
browser=$(command -v chromium || command -v chromium-browser || command -v google-chrome || true)
if [ -z "$browser" ]; then
  echo "no chromium / google-chrome on PATH (Debian: apt-get install chromium)" >&2
  exit 2
fi
flags=(--headless --no-sandbox --disable-gpu --hide-scrollbars)
"$browser" "${flags[@]}" --window-size=1100,900 \
  --screenshot="$dir/screenshot.png" "file://$page" 2>/dev/null
echo "screenshot: $dir/screenshot.png"
# A copy of the page whose script reports the loaded video in the DOM.
probe=$(mktemp "$dir/.probe.XXXXXX.html")
trap 'rm -f "$probe"' EXIT
sed 's#</body>#<script>const v=document.querySelector("video");v.muted=true;v.addEventListener("loadeddata",()=>{document.body.dataset.video=v.currentSrc.split("/").pop()+" "+v.videoWidth+"x"+v.videoHeight+" "+v.duration.toFixed(2)+" s";});v.load();</script></body>#' \
  "$page" > "$probe"
loaded=$("$browser" "${flags[@]}" --autoplay-policy=no-user-gesture-required \
  --virtual-time-budget=5000 --dump-dom "file://$probe" 2>/dev/null \
  | grep -o 'data-video="[^"]*"' || true)
if [ -z "$loaded" ]; then
  echo "the browser did not load the page's video" >&2
  exit 1
fi
echo "video: ${loaded#data-video=}"
