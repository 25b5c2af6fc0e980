"""The resident-memory curve of a long `forecastocc train` (and optionally `predict`) run: samples
VmRSS of /proc/PID/status every --interval seconds against the steps done (metrics.jsonl lines)
or windows written, prints one line per --every steps, and plots the curve with axes and a
legend (SVG, or PNG by extension). The CI soak test (crates/occ-cli/tests/soak.rs) checks 300
steps and 200 windows; this shows what a longer run does.

    .venv/bin/python tools/memory_curve.py --data DATA --steps 3000 --out memory.svg \
        [--bin target/release/forecastocc] [--preset tiny] [--predict]

DATA is a nuScenes-format dataset (e.g. `forecastocc synth --scenes 1 --val-scenes 0 --keyframes
207 --image-size 32x18 --out DATA`). The run goes to a temporary folder, removed afterwards.
"""
import argparse
import os
import subprocess
import tempfile
import time


def rss_mb(pid):
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def count_lines(path):
    try:
        with open(path, 'rb') as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


def count_npz(path):
    try:
        return sum(1 for n in os.listdir(path) if n.endswith('.npz'))
    except OSError:
        return 0


def sample(cmd, progress, interval, every, label):
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    samples, next_print = [], 0
    while proc.poll() is None:
        mb = rss_mb(proc.pid)
        if mb is not None:
            done = progress()
            samples.append((done, mb))
            if done >= next_print:
                print(f'{label} {done:>7}  RSS {mb:8.1f} MB', flush=True)
                next_print = done + every
        time.sleep(interval)
    err = proc.stderr.read().decode(errors='replace')
    if proc.returncode != 0:
        raise SystemExit(f'{" ".join(cmd)} failed ({proc.returncode}):\n{err}')
    return samples


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--data', required=True, help='nuScenes-format dataset to train on')
    ap.add_argument('--steps', type=int, default=3000, help='training steps (default 3000)')
    ap.add_argument('--preset', default='tiny', help='model preset (default tiny)')
    ap.add_argument('--bin', default='target/release/forecastocc', help='the binary')
    ap.add_argument('--predict', action='store_true',
                    help='then predict the train split with the result, sampled per window')
    ap.add_argument('--interval', type=float, default=0.1, help='seconds between samples')
    ap.add_argument('--every', type=int, default=250, help='print a line every N steps')
    ap.add_argument('--out', default='memory.svg', help='plot file (.svg or .png)')
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        run = os.path.join(tmp, 'run')
        train = sample([args.bin, 'train', '--preset', args.preset, '--stage', 'current',
                        '--epochs', '100000', '--warmup', '0', '--checkpoint-every', '500',
                        '--max-steps', str(args.steps), '--data', args.data, '--run', run],
                       lambda: count_lines(os.path.join(run, 'metrics.jsonl')),
                       args.interval, args.every, 'step')
        pred = []
        if args.predict:
            out = os.path.join(tmp, 'pred')
            pred = sample([args.bin, 'predict', '--weights', run, '--data', args.data,
                           '--split', 'train', '--pngs', '0', '--out', out],
                          lambda: count_npz(out + '.partial'), args.interval,
                          max(1, args.every // 5), 'window')
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    panels = 2 if pred else 1
    fig, axes = plt.subplots(1, panels, figsize=(6 * panels, 4), squeeze=False)
    for ax, data, xlabel, name in [(axes[0][0], train, 'training step', 'train'),
                                   *([(axes[0][1], pred, 'windows written', 'predict')]
                                     if pred else [])]:
        xs = [d for d, _ in data if d > 0]
        ys = [m for d, m in data if d > 0]
        ax.plot(xs, ys, label=f'{name} VmRSS')
        ax.set_xlabel(xlabel)
        ax.set_ylabel('resident memory (MB)')
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(loc='lower right')
        ax.set_title(f'{name}, preset {args.preset}')
    fig.tight_layout()
    fig.savefig(args.out)
    first = [m for d, m in train if d >= 30][:20]
    last = [m for _, m in train[-20:]]
    if first and last:
        print(f'train: {max(first):.1f} MB after 30 steps, {max(last):.1f} MB at the end')
    print(f'plot: {args.out}')


if __name__ == '__main__':
    main()
