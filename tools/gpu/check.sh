#!/usr/bin/env bash
# The GPU check, for the lent machine (one H100, 16 cores, PyTorch with CUDA; no Rust, no
# network). Prepare it here with tools/gpu/prepare.sh (binaries, CPU reference outputs, Vulkan
# loaders in .gpu/ and .gl/), then run it there from the repo root:
#
#   for f in .gl/*.deb; do dpkg -x $f /; done; ldconfig; bash tools/gpu/check.sh
#   (device tool: carry [".gpu", ".gl"], timeout_s 600; results in $OUT)
#
# DRY=1 runs every step on this machine at small sizes (tiny preset, 6 training steps,
# PyTorch --small on the CPU), on DEVICE=cpu (default) or gpu-cpu (Mesa's lavapipe): the check
# of the script itself when no GPU is lent.
# Budget on one H100: at most 8 minutes (BUDGET_S, default 480): every step has its own timeout,
# cut to what is left of the budget (less 20 s for the summary), and a step with under 15 s
# left is skipped.
#
# Steps (docs/gpu.md, "GPUs (wgpu), so far"), for each binary in .gpu/bin (wgsl: burn's
# WGSL compiler; spirv: its SPIR-V compiler):
#  a. backend parity of the tiny model against the CPU run saved by prepare.sh: 3 stage-1
#     training steps from the same weights (loss and gradient norm per step) and predict (the
#     arg-max of every voxel);
#  b. `bench --preset official_nuscenes --device gpu --repeat 3`: per-stage times and FPS, with
#     the GPU's memory sampled by nvidia-smi every 100 ms (peak);
# then once:
#  c. the PyTorch reference (tools/bench_pytorch.py --device cuda) on the same GPU, same
#     preset and shapes, side by side with the WGSL bench;
#  d. STEPS (50) stage-2 training steps of official_nuscenes at batch 1 on a synthetic
#     1600x900 set: step times, and the GPU memory after step 10 and after the last step
#     (burn issues #4792 and #5212 report leaks on wgpu and cuda).
# Everything lands in $OUT (or target-model/gpu_check): summary.json and summary.md.
set -uo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
G="$root/.gpu"
R=${OUT:-$root/target-model/gpu_check}
mkdir -p "$R"
W=$(mktemp -d)
PY=${PY:-python3}
if [ "${DRY:-0}" = 1 ]; then
  DEVICE=${DEVICE:-cpu} PRESET=tiny STEPS=${STEPS:-6} TORCH_ARGS="--small --no-verify" TORCH_DEVICE=cpu
  SYNTH_SIZE=400x225 PY=${PY_DRY:-$root/.venv/bin/python}
else
  DEVICE=${DEVICE:-gpu} PRESET=${PRESET:-official_nuscenes} STEPS=${STEPS:-50}
  TORCH_ARGS="" TORCH_DEVICE=${TORCH_DEVICE:-cuda} SYNTH_SIZE=1600x900
fi
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp/xdg}
mkdir -p "$XDG_RUNTIME_DIR"
log() { echo "[$(date +%T)] $*" | tee -a "$R/check.log"; }
DEADLINE=$((SECONDS + ${BUDGET_S:-480} - 20))
# `t N`: the timeout for a step that may take N s, cut to the budget left (0: skip it).
t() {
  local left=$((DEADLINE - SECONDS))
  if [ "$left" -lt 15 ]; then echo 0; elif [ "$1" -lt "$left" ]; then echo "$1"; else echo "$left"; fi
}
# `run_for N cmd...`: the command under `timeout $(t N)`, or a log line when out of budget.
run_for() {
  local lim
  lim=$(t "$1")
  shift
  if [ "$lim" = 0 ]; then log "   skipped (budget spent): $1 ${2:-}"; return 124; fi
  timeout "$lim" "$@"
}

log "device $DEVICE, preset $PRESET, $STEPS training steps, work dir $W"
{ nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>/dev/null \
  || echo "no nvidia-smi"; } | tee -a "$R/check.log"
{ command -v vulkaninfo >/dev/null && vulkaninfo --summary 2>/dev/null \
  | grep -E "deviceName|driverName|apiVersion"; } | tee -a "$R/check.log" || true

# GPU memory sampler: "unix_time lines_of_FILE memory_used_MiB" every 100 ms, while running.
sample_start() { # out-file [file-whose-lines-to-count]
  local out=$1 count=${2:-}
  (
    while :; do
      m=$(nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits 2>/dev/null | head -1)
      n=0
      [ -n "$count" ] && [ -f "$count" ] && n=$(wc -l < "$count")
      echo "$(date +%s.%N) $n ${m:-0}"
      sleep 0.1
    done
  ) > "$out" &
  SAMPLER=$!
}
sample_stop() { kill "$SAMPLER" 2>/dev/null; wait "$SAMPLER" 2>/dev/null; }

bins=()  # WGSL first: it is the one the later steps use
for name in wgsl spirv; do
  z="$G/bin/forecastocc-$name.xz"
  [ -f "$z" ] || continue
  "$PY" -c "import lzma, shutil, sys; shutil.copyfileobj(lzma.open(sys.argv[1]), open(sys.argv[2], 'wb'))" \
    "$z" "$W/forecastocc-$name" && chmod +x "$W/forecastocc-$name" && bins+=("$name")
done
[ ${#bins[@]} -gt 0 ] || { log "no binaries in $G/bin: run tools/gpu/prepare.sh first"; exit 1; }
log "binaries: ${bins[*]}"

# the parity data set, written again with prepare.sh's seed and checked byte for byte
"$W/forecastocc-${bins[0]}" synth --format nuscenes --scenes 2 --keyframes 8 --out "$W/ref_data" \
  --seed 1 >/dev/null
if (cd "$W/ref_data" && sha256sum --quiet -c "$G/ref/data.sha256"); then
  log "parity data: identical to the CPU run's ($(wc -l < "$G/ref/data.sha256") files)"
else
  log "parity data differs from the CPU run's: parity results below are not comparable"
fi

# a. backend parity of the tiny model ------------------------------------------------------
for b in "${bins[@]}"; do
  BIN="$W/forecastocc-$b"
  log "a. [$b] 3 stage-1 steps and predict on $DEVICE"
  (cd "$W" && run_for 90 "$BIN" train --config "$G/ref/tiny_nodrop.toml" --stage current \
    --data "$W/ref_data" --run "s1_$b" --init-from "$G/ref/init/checkpoints/step-00000003.ckpt" \
    --max-steps 3 --device "$DEVICE" > "$R/parity_train_$b.log" 2>&1) \
    || log "   train failed (rc $?): $R/parity_train_$b.log"
  (cd "$W" && run_for 60 "$BIN" predict --weights "$G/ref/init" --data "$W/ref_data" \
    --out "pred_$b" --device "$DEVICE" --pngs 0 > "$R/parity_predict_$b.log" 2>&1) \
    || log "   predict failed (rc $?): $R/parity_predict_$b.log"
  "$PY" - "$G/ref" "$W" "$b" "$R/parity_$b.json" <<'PY' | tee -a "$R/check.log"
import glob, json, os, sys
import numpy as np
ref, work, b, out = sys.argv[1:]
res = {'binary': b}
def rows(p):
    return [json.loads(l) for l in open(p)] if os.path.isfile(p) else []
cpu, dev = rows(f'{ref}/s1_cpu/metrics.jsonl'), rows(f'{work}/s1_{b}/metrics.jsonl')
res['steps'] = [{'step': a['step'], 'loss_cpu': a['loss'], 'loss_dev': d['loss'],
                 'loss_rel': abs(a['loss'] - d['loss']) / abs(a['loss']),
                 'grad_norm_rel': abs(a['grad_norm'] - d['grad_norm']) / a['grad_norm']}
                for a, d in zip(cpu, dev)]
agree = total = 0
files = sorted(glob.glob(f'{ref}/pred_cpu/*.npz'))
for f in files:
    p = os.path.join(work, f'pred_{b}', os.path.basename(f))
    if os.path.isfile(p):
        x, y = np.load(f)['semantics'], np.load(p)['semantics']
        agree += int((x == y).sum())
        total += x.size
res['predict_windows'] = len(files)
res['argmax_agreement'] = agree / total if total else None
ok = len(res['steps']) == 3 and all(s['loss_rel'] < 1e-4 and s['grad_norm_rel'] < 1e-3
                                    for s in res['steps'][:1]) \
    and res['argmax_agreement'] is not None and res['argmax_agreement'] >= 0.9999
res['pass'] = bool(ok)
json.dump(res, open(out, 'w'), indent=1)
loss_rel = ', '.join('%.1e' % s['loss_rel'] for s in res['steps']) or '-'
gn_rel = ', '.join('%.1e' % s['grad_norm_rel'] for s in res['steps']) or '-'
print(f"   [{b}] parity {'PASS' if ok else 'FAIL'}: loss rel {loss_rel}; grad norm rel {gn_rel}; "
      f"arg-max agreement {res['argmax_agreement']} over {len(files)} windows (step 1 within "
      f"1e-4 / 1e-3, arg-max >= 99.99 %)")
PY
done

# b. bench, both compilers -----------------------------------------------------------------
for b in "${bins[@]}"; do
  log "b. [$b] bench --preset $PRESET --device $DEVICE --repeat 3"
  sample_start "$R/bench_mem_$b.txt"
  run_for 120 "$W/forecastocc-$b" bench --preset "$PRESET" --device "$DEVICE" --repeat 3 \
    --json "$R/bench_$b.json" > "$R/bench_$b.log" 2>&1 || log "   bench failed (rc $?): $R/bench_$b.log"
  sample_stop
  tail -16 "$R/bench_$b.log" | tee -a "$R/check.log"
done

# c. PyTorch on the same device --------------------------------------------------------------
log "c. tools/bench_pytorch.py --device $TORCH_DEVICE $TORCH_ARGS"
rust_json="$R/bench_${bins[0]}.json"
rust_arg=()
[ "${DRY:-0}" != 1 ] && [ -f "$rust_json" ] && rust_arg=(--rust "$rust_json")
# shellcheck disable=SC2086
(cd "$root" && run_for 90 "$PY" tools/bench_pytorch.py --device "$TORCH_DEVICE" $TORCH_ARGS \
  --threads 16 --runs 3 --no-flops --skip-current-slot --json-out "$R/torch.json" "${rust_arg[@]}" \
  > "$R/torch.log" 2>&1) || log "   bench_pytorch failed (rc $?): $R/torch.log"
grep -E "total|peak|Rust" "$R/torch.log" | tee -a "$R/check.log"

# d. training steps and memory growth --------------------------------------------------------
log "d. $STEPS stage-2 steps of $PRESET at batch 1 on $DEVICE (synthetic $SYNTH_SIZE set)"
BIN="$W/forecastocc-${bins[0]}"
(cd "$W" && run_for 40 "$BIN" synth --format nuscenes --scenes 2 --keyframes 12 \
  --image-size "$SYNTH_SIZE" --out train_data > "$R/synth.log" 2>&1) || log "   synth failed: $R/synth.log"
sample_start "$R/train_mem.txt" "$W/train/metrics.jsonl"
(cd "$W" && run_for 180 "$BIN" train --preset "$PRESET" --stage forecast --data train_data \
  --run train --max-steps "$STEPS" --batch-size 1 --checkpoint-every 100000 --device "$DEVICE" \
  > "$R/train.log" 2>&1) || log "   train failed (rc $?): $R/train.log"
sample_stop
cp "$W/train/metrics.jsonl" "$R/train_metrics.jsonl" 2>/dev/null || true

"$PY" - "$R" "$DEVICE" "$PRESET" "$STEPS" "${bins[@]}" <<'PY' | tee -a "$R/check.log"
import json, os, statistics, sys
R, device, preset, steps, *bins = sys.argv[1:]
steps = int(steps)
def load(p):
    try:
        return json.load(open(p))
    except (OSError, ValueError):
        return None
def mem_rows(p):
    try:
        return [tuple(float(x) for x in l.split()) for l in open(p) if len(l.split()) == 3]
    except OSError:
        return []
s = {'device': device, 'preset': preset, 'parity': {}, 'bench': {}}
for b in bins:
    s['parity'][b] = load(f'{R}/parity_{b}.json')
    bench = load(f'{R}/bench_{b}.json')
    mem = mem_rows(f'{R}/bench_mem_{b}.txt')
    s['bench'][b] = None if bench is None else {
        'total_s': bench.get('total_s'), 'fps': 1 / bench['total_s'] if bench.get('total_s') else None,
        'stages': {st['name']: st.get('seconds') for st in bench.get('stages', [])},
        'peak_gpu_mib': max((m[2] for m in mem), default=None)}
torch = load(f'{R}/torch.json')
if torch:
    v = torch['variants'][-1]
    s['pytorch'] = {'variant': v['variant'], 'total_s': v['total_s'], 'fps': 1 / v['total_s'],
                    'peak_gpu_bytes': v.get('peak_gpu_bytes'), 'device': torch.get('device')}
rows = []
try:
    rows = [json.loads(l) for l in open(f'{R}/train_metrics.jsonl')]
except OSError:
    pass
mem = mem_rows(f'{R}/train_mem.txt')
def mem_after(step):  # first sample once the metrics file holds `step` lines
    return next((m[2] for m in mem if m[1] >= step), None)
last = rows[-1]['step'] if rows else 0
s['train'] = {'steps_done': last, 'steps_asked': steps,
              'step_s_median_after_5': statistics.median([r['step_s'] for r in rows[5:]])
              if len(rows) > 5 else None,
              'gpu_mib_after_step_10': mem_after(10), f'gpu_mib_after_step_{last}': mem_after(last),
              'loss_first_last': [rows[0]['loss'], rows[-1]['loss']] if rows else None}
json.dump(s, open(f'{R}/summary.json', 'w'), indent=1)
lines = [f'# GPU check: {device}, {preset}', '']
for b in bins:
    p, bb = s['parity'][b], s['bench'][b]
    lines.append(f"- {b}: parity {'PASS' if p and p.get('pass') else 'FAIL or missing'}; bench "
                 + (f"{bb['total_s']:.3f} s = {bb['fps']:.2f} FPS, peak GPU {bb['peak_gpu_mib']} MiB"
                    if bb and bb['total_s'] else 'missing'))
if 'pytorch' in s:
    t = s['pytorch']
    lines.append(f"- PyTorch ({t['device']}, {t['variant']}): {t['total_s']:.3f} s = {t['fps']:.2f} FPS")
t = s['train']
lines.append(f"- training: {t['steps_done']}/{steps} steps, median step {t['step_s_median_after_5']} s, "
             f"GPU memory after step 10 {t['gpu_mib_after_step_10']} MiB, after step {t['steps_done']} "
             f"{t.get(f'gpu_mib_after_step_{last}')} MiB")
open(f'{R}/summary.md', 'w').write('\n'.join(lines) + '\n')
print('\n'.join(lines))
PY
rm -rf "$W"
