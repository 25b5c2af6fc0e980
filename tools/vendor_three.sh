#!/usr/bin/env bash
# Re-makes crates/occ-eval/assets/three.bundle.min.js, the three.js build that `forecastocc view`
# inlines into its HTML files (so they open offline, with no CDN): three.js and esbuild from the
# npm registry, bundled from tools/viewer/three-entry.js into one minified IIFE (global THREE).
# Pinned versions; the file's sha256 is recorded in crates/occ-eval/assets/README.md.
#   bash tools/vendor_three.sh
set -euo pipefail
cd "$(dirname "$0")/.."
THREE_VERSION=0.182.0
ESBUILD_VERSION=0.27.7
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cp tools/viewer/three-entry.js "$work/entry.js"
(cd "$work" && npm init -y >/dev/null \
  && npm install --no-audit --no-fund --silent "three@$THREE_VERSION" "esbuild@$ESBUILD_VERSION" \
  && node_modules/.bin/esbuild entry.js --bundle --format=iife --global-name=THREE --minify \
       --legal-comments=inline --log-level=warning --outfile=bundle.js)
out=crates/occ-eval/assets/three.bundle.min.js
{
  echo "/* three.js $THREE_VERSION (MIT, https://threejs.org), the exports of tools/viewer/three-entry.js,"
  echo "   bundled by esbuild $ESBUILD_VERSION with tools/vendor_three.sh. Do not edit. */"
  cat "$work/bundle.js"
} > "$out.tmp"
mv "$out.tmp" "$out"
sha256sum "$out"
