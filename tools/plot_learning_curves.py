"""Stage-1 learning curves: held-out val mIoU (ForecastOcc convention, current frame) against
optimizer steps, one curve per training-set size, with the grid's ceiling as a line.

    .venv/bin/python tools/plot_learning_curves.py --ceiling 17.5 --out docs/learning_curves.svg \
        "10 scenes (8 train)=curves/train10.log" "40 scenes=curves/train40.log" ...

Each log holds the `RESULT heldout forecastocc: mIoU X ...  | steps N ...` lines that
`examples/stage1_probe.rs` prints with STAGE1_PROBE_HELDOUT set (one per resumed step count).
Also writes the points as CSV beside the SVG.
"""

import argparse
import csv
import os
import re

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

LINE = re.compile(r'^RESULT heldout forecastocc: mIoU ([0-9.]+) IoU ([0-9.]+) \|.*\| steps (\d+) ')


def points(path):
    out = {}
    with open(path) as f:
        for line in f:
            m = LINE.match(line)
            if m:
                out[int(m.group(3))] = (float(m.group(1)), float(m.group(2)))
    return sorted((s, v[0], v[1]) for s, v in out.items())


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('curves', nargs='+', help='LABEL=LOG')
    p.add_argument('--ceiling', type=float, required=True,
                   help="the grid's ceiling on the held-out val (examples/grid_ceiling.rs)")
    p.add_argument('--target', type=float, default=None, help='a goal to draw as a dotted line')
    p.add_argument('--out', required=True)
    args = p.parse_args()
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    rows = []
    for spec in args.curves:
        label, path = spec.split('=', 1)
        pts = points(path)
        if not pts:
            continue
        ax.plot([s for s, _, _ in pts], [m for _, m, _ in pts], marker='o', label=label)
        rows += [(label, s, m, i) for s, m, i in pts]
    ax.axhline(args.ceiling, color='grey', linestyle='--',
               label=f"the 2 m grid's ceiling ({args.ceiling:.1f})")
    if args.target is not None:
        ax.axhline(args.target, color='tab:red', linestyle=':', label=f'the zoo goal ({args.target:g})')
    ax.set_xscale('log', base=2)
    steps = sorted({r[1] for r in rows})
    ax.set_xticks(steps)
    ax.set_xticklabels([str(s) for s in steps])
    ax.set_xlabel('optimizer steps (batch 1)')
    ax.set_ylabel('held-out val mIoU (%), current frame')
    ax.set_ylim(0, args.ceiling * 1.1)
    ax.set_title('Stage 1 (demo preset) on the held-out synthetic val (20 scenes)')
    ax.grid(True, color='#e6e6e6')
    ax.legend(loc='center left', bbox_to_anchor=(1.02, 0.5), frameon=False)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    tmp = args.out + '.tmp.svg'
    fig.savefig(tmp, bbox_inches='tight')
    os.replace(tmp, args.out)
    with open(os.path.splitext(args.out)[0] + '.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['training set', 'steps', 'heldout_miou', 'heldout_iou'])
        w.writerows(rows)
    print(f'wrote {args.out} ({len(rows)} points)')


if __name__ == '__main__':
    main()
