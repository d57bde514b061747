#!/usr/bin/env python3
"""mAP50 (and mAP50-95) against epochs of yolov5 training runs, from their results.csv.

    python models/plot_map.py OUT.png RUN_DIR [RUN_DIR ..] [--label NAME ..] [--title T]

Each run is one line per metric: mAP50 solid, mAP50-95 dashed, on the run's own validation
split (the one it picks its best epoch on). Needs matplotlib (in the training venv).
"""

import argparse
import csv
from pathlib import Path


def read(run):
    rows = list(csv.DictReader((Path(run) / "results.csv").open()))
    key = lambda r, k: next(v for n, v in r.items() if n.strip() == k)
    epochs = [int(key(r, "epoch")) for r in rows]
    return epochs, [float(key(r, "metrics/mAP_0.5")) for r in rows], [float(key(r, "metrics/mAP_0.5:0.95")) for r in rows]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out")
    p.add_argument("runs", nargs="+")
    p.add_argument("--label", action="append", default=[])
    p.add_argument("--title", default="validation mAP against epochs")
    a = p.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for i, run in enumerate(a.runs):
        name = a.label[i] if i < len(a.label) else Path(run).name
        e, m50, m = read(run)
        line, = ax.plot(e, m50, label=f"{name}: mAP50 (best {max(m50):.3f})")
        ax.plot(e, m, "--", color=line.get_color(), label=f"{name}: mAP50-95")
    ax.set_xlabel("epoch")
    ax.set_ylabel("mAP")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.set_title(a.title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(a.out)
    print(a.out)


if __name__ == "__main__":
    main()
