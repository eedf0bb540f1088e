#!/usr/bin/env bash
# Rebuild the viewer's three.js bundle from the npm registry (pinned versions).
# The result is committed (src/vertebraflow/views/viewer_assets/), so neither `make run` nor
# the tests need npm or a network; run this only to change the three.js version.
set -euo pipefail
cd "$(dirname "$0")"
THREE=0.187.0
ESBUILD=0.28.2
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cp entry.js "$work/"
(cd "$work" && npm init -y >/dev/null && npm install --no-audit --no-fund --silent "three@$THREE" "esbuild@$ESBUILD" \
  && npx esbuild entry.js --bundle --format=iife --global-name=THREE --minify --legal-comments=inline \
       --outfile=three.bundle.min.js)
out=../../src/vertebraflow/views/viewer_assets
cp "$work/three.bundle.min.js" "$out/three.bundle.min.js"
cp "$work/node_modules/three/LICENSE" "$out/LICENSE.three.txt"
printf 'three %s (npm), OrbitControls from three/examples/jsm; bundled with esbuild %s by tools/viewer_bundle/build.sh\n' \
  "$THREE" "$ESBUILD" > "$out/VERSION.txt"
echo "wrote $out/three.bundle.min.js ($(wc -c < "$out/three.bundle.min.js") bytes)"
