#!/usr/bin/env bash
# Rebuild the viewer's vendored three.js: the pinned `three` from the npm registry, only the
# names scripts/three_entry.js lists, bundled and minified by the pinned esbuild into one
# ES module, with three's licence beside it. The output is committed (docs/viewer.md says
# why), so installing or running vgiga needs neither node nor npm; run this to move the pin.
#   scripts/refresh_three.sh            # needs node and npm
set -euo pipefail
cd "$(dirname "$0")/.."

THREE_VERSION=0.187.0
ESBUILD_VERSION=0.28.2
DEST=service/vgiga_service/viewer_assets/vendor

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
npm install --silent --no-save --no-audit --no-fund --prefix "$work" \
  "three@$THREE_VERSION" "esbuild@$ESBUILD_VERSION" >/dev/null
cp scripts/three_entry.js "$work/entry.js"
"$work/node_modules/.bin/esbuild" "$work/entry.js" --bundle --minify --format=esm \
  --legal-comments=none --log-level=warning --outfile="$work/three.min.js"
mkdir -p "$DEST"
{
  echo "/* three.js $THREE_VERSION (MIT, see LICENSE-three.txt), bundled by scripts/refresh_three.sh */"
  cat "$work/three.min.js"
} > "$DEST/.three.min.js.tmp"
mv "$DEST/.three.min.js.tmp" "$DEST/three.min.js"
cp "$work/node_modules/three/LICENSE" "$DEST/LICENSE-three.txt"
echo "$THREE_VERSION" > "$DEST/THREE_VERSION"
ls -l "$DEST"
