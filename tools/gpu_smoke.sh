#!/usr/bin/env bash
# The GPU code path (docs/gpu.md, "GPUs (wgpu), so far") against the CPU, on any Vulkan adapter:
# lavapipe by default (`apt-get install mesa-vulkan-drivers`), a real GPU with DEVICE=gpu.
#   CARGO_TARGET_DIR=target-gpu cargo build --release -p occ-cli --features gpu
#   BIN=target-gpu/release/forecastocc bash tools/gpu_smoke.sh [WORK_DIR]
# 1. bench --preset tiny on the device (every stage runs) and on the CPU;
# 2. a synthetic nuScenes set (2 scenes x 8 keyframes);
# 3. stage 1 for 3 steps on the CPU, then 3 steps of both devices from that checkpoint with the
#    ASPP dropout off (its random masks differ between backends): the losses and gradient
#    norms of the two runs are printed side by side;
# 4. stage 2 for 2 steps on the device;
# 5. predict with one checkpoint on both devices and the arg-max agreement.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
BIN=${BIN:-$root/target-gpu/release/forecastocc}
DEVICE=${DEVICE:-gpu-cpu}
PY=${PY:-$root/.venv/bin/python}
W=${1:-$(mktemp -d)}
mkdir -p "$W"
cd "$W"
echo "work dir $W, device $DEVICE"
command -v vulkaninfo >/dev/null && vulkaninfo --summary 2>/dev/null | grep -E "deviceName|driverName" || true
echo "== bench tiny on $DEVICE"
"$BIN" bench --preset tiny --device "$DEVICE" --json bench_gpu.json 2>&1 | grep -v XDG_RUNTIME | tail -16
echo "== bench tiny on cpu"
"$BIN" bench --preset tiny --device cpu --json bench_cpu.json 2>&1 | tail -3
"$BIN" synth --format nuscenes --scenes 2 --keyframes 8 --out data --seed 1 >/dev/null
sed 's/aspp_dropout = 0.5/aspp_dropout = 0.0/' "$root/configs/tiny.toml" > tiny_nodrop.toml
"$BIN" train --config tiny_nodrop.toml --stage current --data data --run init --max-steps 3 >/dev/null
for dev in cpu "$DEVICE"; do
  echo "== stage 1, 3 steps on $dev from the same weights"
  "$BIN" train --config tiny_nodrop.toml --stage current --data data --run "s1_$dev" \
    --init-from init/checkpoints/step-00000003.ckpt --max-steps 3 --device "$dev" 2>&1 | grep -v XDG_RUNTIME | head -1
done
"$PY" - "$DEVICE" <<'PY'
import json, sys
dev = sys.argv[1]
rows = [[json.loads(l) for l in open(f's1_{d}/metrics.jsonl')] for d in ('cpu', dev)]
for a, b in zip(*rows):
    print(f"step {a['step']}: loss {a['loss']:.7f} vs {b['loss']:.7f} (rel {abs(a['loss'] - b['loss']) / abs(a['loss']):.1e}), "
          f"grad norm {a['grad_norm']:.7f} vs {b['grad_norm']:.7f} (rel {abs(a['grad_norm'] - b['grad_norm']) / a['grad_norm']:.1e})")
PY
echo "== stage 2, 2 steps on $DEVICE"
"$BIN" train --preset tiny --stage forecast --data data --run s2 \
  --init-from init/checkpoints/step-00000003.ckpt --max-steps 2 --device "$DEVICE" 2>&1 | grep -v XDG_RUNTIME | head -1
for dev in cpu "$DEVICE"; do
  echo "== predict on $dev"
  "$BIN" predict --weights init --data data --out "pred_$dev" --device "$dev" --pngs 0 2>&1 | grep -v XDG_RUNTIME | head -1
done
"$PY" - "$DEVICE" <<'PY'
import glob, os, sys
import numpy as np
dev = sys.argv[1]
agree = total = 0
files = sorted(glob.glob('pred_cpu/*.npz'))
for f in files:
    a = np.load(f)['semantics']
    b = np.load(os.path.join(f'pred_{dev}', os.path.basename(f)))['semantics']
    agree += int((a == b).sum())
    total += a.size
print(f'predict cpu vs {dev}: {len(files)} windows, arg-max agreement {100 * agree / max(total, 1):.4f} %')
PY
