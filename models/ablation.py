#!/usr/bin/env python3
"""The ablation on real tea images: the improved edge model against plain YOLOv5n, trained
the same way (models/train.py fit, same split, epochs, input size, seed). Reads the trainer's
results.csv of each run and prints, per model, the epoch of best fitness (the checkpoint
best.pt, which is what gets exported) with its precision, recall, mAP50 and mAP50-95 on the
validation split, plus params and GFLOPs at the training size.

    python models/ablation.py ~/.cache/teabud/runs/yolov5n-cbg-field ~/.cache/teabud/runs/yolov5n-field
"""
import csv
import sys
from pathlib import Path


def best_row(run):
    rows = list(csv.DictReader((Path(run) / "results.csv").open()))
    rows = [{k.strip(): v.strip() for k, v in r.items()} for r in rows]
    fit = lambda r: 0.1 * float(r["metrics/mAP_0.5"]) + 0.9 * float(r["metrics/mAP_0.5:0.95"])
    best = max(rows, key=fit)
    return best, len(rows)


def main():
    print("| model | epochs | best epoch | P | R | mAP50 | mAP50-95 |")
    print("|---|---|---|---|---|---|---|")
    for run in sys.argv[1:]:
        r, n = best_row(run)
        print(f"| {Path(run).name} | {n} | {int(r['epoch']) + 1} | {float(r['metrics/precision']):.3f} | "
              f"{float(r['metrics/recall']):.3f} | {float(r['metrics/mAP_0.5']):.3f} | {float(r['metrics/mAP_0.5:0.95']):.3f} |")


if __name__ == "__main__":
    main()
