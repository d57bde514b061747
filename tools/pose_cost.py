#!/usr/bin/env python3
"""What the pose stage costs per bud, on recordings cut with their true boxes.

    python3 tools/pose_cost.py target/release/teabud samples/field /tmp/recS500 ... [--workers 1]

Runs `teabud replay R --detector truth` on each recording (lossless) with the budgets lifted
(`pose_ms` 1000, `total_ms` 100000, `extract_ms` 1000, so that no pose is cut short) and
`[pipeline] workers` as given (1 by default: no worker slows another), and prints the mean,
p50, p90, p99 and max of `buds[].times_ms.pose` over all of them, and how many poses showed a
hidden stem or were trimmed, with their mean times. Times vary by 10-20 % from run to run on a
shared machine: compare runs made one after the other. No dependencies beyond Python.
"""
import argparse
import json
import subprocess
import tempfile
from pathlib import Path


def main():
    p = argparse.ArgumentParser()
    p.add_argument("teabud")
    p.add_argument("recordings", nargs="+")
    p.add_argument("--workers", type=int, default=1)
    a = p.parse_args()
    buds = []
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "lifted.toml"
        config.write_text(
            "[budget]\npose_ms = 1000\ntotal_ms = 100000\nextract_ms = 1000\n"
            f"[pipeline]\nworkers = {a.workers}\n"
        )
        for rec in a.recordings:
            out = subprocess.run(
                [a.teabud, "replay", rec, "--detector", "truth", "--quiet", "--config", str(config)],
                capture_output=True, text=True, check=True,
            ).stdout
            buds += [b for line in out.splitlines() for b in json.loads(line)["buds"]]
    timed = [b for b in buds if b.get("pose") and b.get("times_ms", {}).get("pose") is not None]
    t = sorted(b["times_ms"]["pose"] for b in timed)
    if not t:
        raise SystemExit("no poses")
    q = lambda f: t[min(len(t) - 1, int(f * len(t)))]
    print(f"{len(t)} poses: pose ms mean {sum(t) / len(t):.2f}, p50 {q(0.5):.2f}, p90 {q(0.9):.2f}, "
          f"p99 {q(0.99):.2f}, max {t[-1]:.1f}")
    for name, pick in [("stem hidden", lambda b: b.get("stem_hidden")),
                       ("trimmed", lambda b: (b.get("trimmed") or 0) > 0)]:
        s = [b["times_ms"]["pose"] for b in timed if pick(b)]
        if s:
            print(f"  {name}: {len(s)} poses, mean {sum(s) / len(s):.2f} ms")


if __name__ == "__main__":
    main()
