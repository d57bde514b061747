#!/usr/bin/env python3
"""Where the pose stage's tail goes: the per-cloud rows of `teabud eval-pose --per-cloud`,
grouped by how many start hypotheses were fitted, whether a trim's refit ran, and which
hypothesis the reported pose came from.

    teabud synth clouds /tmp/above --n 500 --seed 4200 --noise 2 \\
        --elevation-min-deg 60 --elevation-max-deg 90 --occlusion-min 0.1 --occlusion-max 0.4
    teabud eval-pose /tmp/above --methods opvsm --up-from-gt --per-cloud /tmp/above.jsonl
    python3 tools/pose_tail.py /tmp/above.jsonl [--method opvsm] [--over 5]

Prints the time quantiles, then per number of fits (per refit count, per winning hypothesis:
0 rooted geodesic, 1 tips, 2 rooted geodesic with a spare arm) the clouds, their
share of all the time, their mean and largest time and how many of them are correct, and
what share of the clouds and of the time lies over `--over` ms. Times are one machine's, as
measured: compare runs made one after the other. No dependencies beyond Python.
"""
import argparse
import json
import math
from collections import defaultdict


def quantile(sorted_values, q):
    """The value at rank ceil(q * n) (1-based), as eval-pose's own quantiles."""
    n = len(sorted_values)
    rank = min(n, max(1, math.ceil(q * n)))
    return sorted_values[rank - 1]


def table(title, rows, key, total):
    groups = defaultdict(list)
    for r in rows:
        groups[key(r)].append(r)
    print(f"{title:>8} {'clouds':>7} {'time share':>10} {'mean ms':>8} {'max ms':>7} {'correct':>8}")
    for k in sorted(groups):
        g = groups[k]
        t = [r["time_ms"] for r in g]
        correct = sum(bool(r["correct"]) for r in g)
        print(f"{k:>8} {len(g):>7} {100 * sum(t) / total:>9.1f}% {sum(t) / len(g):>8.2f} "
              f"{max(t):>7.2f} {100 * correct / len(g):>7.1f}%")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("rows", nargs="+", help="eval-pose --per-cloud files (JSON Lines)")
    p.add_argument("--method", default="opvsm")
    p.add_argument("--over", type=float, default=5.0, help="the per-bud budget to count against, ms")
    a = p.parse_args()
    rows = []
    for f in a.rows:
        with open(f) as fh:
            rows += [r for r in map(json.loads, fh) if r["method"] == a.method]
    rows = [r for r in rows if r.get("time_ms") is not None]
    if not rows:
        raise SystemExit(f"no timed rows of method {a.method} (eval-pose --per-cloud writes them)")
    t = sorted(r["time_ms"] for r in rows)
    total = sum(t)
    print(f"{len(t)} clouds: pose ms p50 {quantile(t, 0.5):.2f}, p90 {quantile(t, 0.9):.2f}, "
          f"p99 {quantile(t, 0.99):.2f}, max {t[-1]:.2f}")
    over = [x for x in t if x > a.over]
    print(f"over {a.over:g} ms: {len(over)} clouds ({100 * len(over) / len(t):.1f} %), "
          f"{100 * sum(over) / total:.1f} % of the time")
    table("fits", rows, lambda r: r["fits"], total)
    table("refits", rows, lambda r: r["refits"], total)
    if all(r.get("hypothesis") is not None for r in rows):
        table("won by", rows, lambda r: r["hypothesis"], total)


if __name__ == "__main__":
    main()
