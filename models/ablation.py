#!/usr/bin/env python3
"""The ablation on real tea images: the improved edge model against plain YOLOv5n, trained
the same way (models/train.py fit, same split, schedule, input size, seed). Reads the
trainer's results.csv of each run and prints, per model, the epoch of best fitness (the
checkpoint best.pt, which is what gets exported) with its precision, recall, mAP50 and
mAP50-95 on the validation split. ``--upto E`` considers only the first E epochs of each run:
the same budget when the runs were stopped at different epochs of the same schedule.

    python models/ablation.py [--upto E] ~/.cache/teabud/runs/yolov5n-cbg-field2 ~/.cache/teabud/runs/yolov5n-field2
"""
import argparse
import csv
from pathlib import Path


def rows(run):
    rs = list(csv.DictReader((Path(run) / "results.csv").open()))
    return [{k.strip(): v.strip() for k, v in r.items()} for r in rs]


def fitness(r):
    # The yolov5 trainer's fitness: what picks best.pt.
    return 0.1 * float(r["metrics/mAP_0.5"]) + 0.9 * float(r["metrics/mAP_0.5:0.95"])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+")
    p.add_argument("--upto", type=int, default=None, help="only the first E epochs of each run")
    a = p.parse_args()
    print("| model | epochs run | epochs compared | best epoch | P | R | mAP50 | mAP50-95 |")
    print("|---|---|---|---|---|---|---|---|")
    for run in a.runs:
        rs = rows(run)
        upto = rs[: a.upto] if a.upto else rs
        if a.upto and len(rs) < a.upto:
            raise SystemExit(f"{run}: only {len(rs)} epochs, fewer than --upto {a.upto}")
        r = max(upto, key=fitness)
        print(f"| {Path(run).name} | {len(rs)} | {len(upto)} | {int(r['epoch']) + 1} | {float(r['metrics/precision']):.3f} | "
              f"{float(r['metrics/recall']):.3f} | {float(r['metrics/mAP_0.5']):.3f} | {float(r['metrics/mAP_0.5:0.95']):.3f} |")


if __name__ == "__main__":
    main()
