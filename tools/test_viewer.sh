#!/usr/bin/env bash
# Browser test of `forecastocc view` (crates/occ-eval/assets/viewer.js): headless Chromium opens
# the pages offline with `#selftest` (driven over the DevTools protocol by
# tools/viewer/cdp_selftest.py, in real time), the page renders +1 s and +3 s, reads its pixels
# back and reports; this script checks that
#   - the canvas is not blank (>= 5 % of its pixels differ from the background),
#   - the horizon slider changes the picture (>= 0.5 % of the pixels change),
#   - the JavaScript console shows no error (console.error, uncaught exceptions and unhandled
#     rejections, as the page and the DevTools protocol saw them),
# for a nuScenes page (ground truth + a forecast) and a SemanticKITTI page, and that a page with
# a damaged grid does fail the same check. Prints each page's load time.
# Used by .ci/run; needs chromium (Debian package `chromium`) and python3.
#   bash tools/test_viewer.sh            (FORECASTOCC_BIN=... to use another binary)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${FORECASTOCC_BIN:-target/debug/forecastocc}
[ -x "$bin" ] || cargo build -q -p occ-cli
browser=""
for b in chromium chromium-browser google-chrome; do
  if command -v "$b" >/dev/null 2>&1; then browser=$b; break; fi
done
if [ -z "$browser" ]; then
  echo "test_viewer: no chromium found" >&2
  exit 1
fi
work=$(mktemp -d)
trap '[ -n "${KEEP:-}" ] || rm -rf "$work"' EXIT
"$bin" synth --format nuscenes --scenes 2 --keyframes 8 --image-size 160x90 --out "$work/nusc" >/dev/null
"$bin" baseline copy-gt --data "$work/nusc" --out "$work/pred" --split val >/dev/null
"$bin" baseline future-gt --data "$work/nusc" --out "$work/future" --split val >/dev/null
token=$(basename "$(ls "$work/pred"/*.npz | head -1)" .npz)
"$bin" view "$work/pred/$token.npz" "$work/future/$token.npz" --gt "$work/nusc" \
  --out "$work/nusc.html" >/dev/null
"$bin" synth --format kitti --scenes 2 --keyframes 8 --out "$work/kitti" >/dev/null
"$bin" baseline copy-gt --data "$work/kitti" --out "$work/kpred" --split val >/dev/null
kfile=$(find "$work/kpred" -name '*.npz' | sort | head -1)
"$bin" view "$kfile" --gt "$work/kitti" --out "$work/kitti.html" >/dev/null
# a damaged page: the first grid's base64 cut short, so it cannot be inflated
python3 - "$work/nusc.html" "$work/broken.html" <<'PY'
import sys
s = open(sys.argv[1]).read()
i = s.index('"frames":["') + len('"frames":["')
j = s.index('"', i)
open(sys.argv[2], "w").write(s[:i] + s[i:i + (j - i) // 2] + s[j:])
PY

selftest() { # page -> {"verdict": the page's JSON or null, "console_errors": [...]} on stdout
  timeout 300 python3 tools/viewer/cdp_selftest.py "$browser" "$1" 180
}
check() { # name verdict expect(pass|fail)
  python3 - "$1" "$2" "$3" <<'PY'
import json, sys
name, verdict, expect = sys.argv[1:]
out = json.loads(verdict) if verdict.strip() else {"verdict": None, "console_errors": []}
r = out["verdict"]
if r is None:
    print(f"test_viewer: {name}: the page wrote no verdict (did its script run?); console: "
          f"{out['console_errors']}")
    sys.exit(1 if expect == "pass" else 0)
problems = []
errors = r["errors"] + [e for e in out["console_errors"] if e not in r["errors"]]
if errors:
    problems.append(f"console errors: {errors}")
if r["drawnFraction"] < 0.05:
    problems.append(f"blank canvas: {r['drawnFraction']:.3f} of the pixels drawn")
if r["changedFraction"] < 0.005:
    problems.append(f"the slider did not change the picture ({r['changedFraction']:.4f})")
panels = ", ".join(f"{p['name']} {p['shown']} voxels / {p['drawn']} cubes" for p in r["panels"])
print(f"test_viewer: {name}: loaded in {r['loadMs']} ms, {r.get('frameMs')} ms per orbit frame, "
      f"{r['drawnFraction']:.1%} of "
      f"{r['pixels']} pixels drawn, {r['changedFraction']:.1%} changed by the slider; {panels}")
for p in problems:
    print(f"test_viewer: {name}: {p}")
ok = not problems
if ok != (expect == "pass"):
    print(f"test_viewer: {name}: expected the check to {expect}")
    sys.exit(1)
PY
}
check nuscenes "$(selftest "$work/nusc.html")" pass
check kitti "$(selftest "$work/kitti.html")" pass
check "damaged page" "$(selftest "$work/broken.html")" fail
echo "test_viewer: ok ($browser)"
