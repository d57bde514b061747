#!/usr/bin/env python3
"""A long replay: throughput, latency percentiles and the resident memory over time.

    python3 tools/soak.py target/release/teabud samples/field --loop 100 [--fps 15] [--svg docs/soak.svg]
        [--check-rss-growth MIB] [replay args]

Runs `teabud replay RECORDING --loop N --output jsonl:/dev/null --summary-json ...` (with
`--fps F` paced live at F frames/s, else lossless as fast as it goes), samples VmRSS of the
process every 0.25 s, and prints the summary's throughput and latency with the RSS after the
first 10 % of the run, at the middle and at the end (steady = the last two agree). With
`--svg` it draws RSS against time. No dependencies beyond Python.
"""
import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def rss_kib(pid):
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def svg(samples, path, title):
    w, h, m = 640, 240, 40
    t_max = max(t for t, _ in samples) or 1.0
    r_max = max(r for _, r in samples) / 1024 * 1.1 or 1.0
    pts = " ".join(f"{m + (w - 2 * m) * t / t_max:.1f},{h - m - (h - 2 * m) * (r / 1024) / r_max:.1f}" for t, r in samples)
    Path(path).write_text(f"""<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="11">
<rect width="{w}" height="{h}" fill="white"/>
<text x="{m}" y="16">{title}</text>
<line x1="{m}" y1="{h - m}" x2="{w - m}" y2="{h - m}" stroke="black"/>
<line x1="{m}" y1="{m}" x2="{m}" y2="{h - m}" stroke="black"/>
<text x="{w - m}" y="{h - m + 16}" text-anchor="end">{t_max:.0f} s</text>
<text x="{m - 4}" y="{m + 4}" text-anchor="end">{r_max:.0f}</text>
<text x="{m - 4}" y="{h - m}" text-anchor="end">0</text>
<text x="{m + 4}" y="{m - 6}">RSS, MiB</text>
<polyline fill="none" stroke="#2a7" stroke-width="1.5" points="{pts}"/>
</svg>
""")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("teabud")
    p.add_argument("recording")
    p.add_argument("--loop", type=int, default=100)
    p.add_argument("--fps", type=float)
    p.add_argument("--svg")
    p.add_argument("--check-rss-growth", type=float, metavar="MIB",
                   help="fail unless captured = processed + dropped, no bud failed, and RSS grew by at most MIB from a quarter of the run to its end")
    a, extra = p.parse_known_args()  # anything else goes to teabud replay
    extra = [x for x in extra if x != "--"]
    with tempfile.TemporaryDirectory() as tmp:
        summary = Path(tmp) / "summary.json"
        cmd = [a.teabud, "replay", a.recording, "--loop", str(a.loop), "--quiet",
               "--output", "jsonl:/dev/null", "--summary-json", str(summary), *extra]
        if a.fps:
            cmd += ["--fps", str(a.fps)]
        t0 = time.time()
        proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
        samples = []
        while proc.poll() is None:
            r = rss_kib(proc.pid)
            if r:
                samples.append((time.time() - t0, r))
            time.sleep(0.25)
        err = proc.stderr.read()
        if proc.returncode != 0:
            sys.exit(f"teabud failed ({proc.returncode}):\n{err}")
        s = json.loads(summary.read_text())
    n = len(samples)
    pick = lambda q: samples[min(n - 1, int(q * n))][1] / 1024
    lat = s["stages"]["latency"]
    print(f"frames: {s['captured']} captured, {s['processed']} processed, {s['dropped']} dropped; "
          f"{s.get('hurried', 0)} without the mirror; "
          f"{s['buds']} buds, {s['poses']} poses; {s['fps']:.1f} frames/s over {s['wall_s']:.1f} s")
    print(f"latency ms: p50 {lat['p50']:.1f}, p95 {lat['p95']:.1f}, p99 {lat['p99']:.1f}, max {lat['max']:.1f}")
    for k in ("detect", "extract", "pose"):
        st = s["stages"][k]
        print(f"{k} ms: p50 {st['p50']:.2f}, p99 {st['p99']:.2f}")
    print(f"deadline misses: {s['misses']}")
    print(f"RSS MiB: at 10 % {pick(0.1):.1f}, at 50 % {pick(0.5):.1f}, at the end {pick(0.98):.1f} "
          f"(max {max(r for _, r in samples) / 1024:.1f}); {n} samples")
    if a.check_rss_growth is not None:
        growth = pick(0.98) - pick(0.25)
        problems = []
        if s["captured"] != s["processed"] + s["dropped"]:
            problems.append(f"captured {s['captured']} != processed {s['processed']} + dropped {s['dropped']}")
        if s.get("bud_errors", 0):
            problems.append(f"{s['bud_errors']} buds failed")
        if growth > a.check_rss_growth:
            problems.append(f"RSS grew {growth:.1f} MiB (at most {a.check_rss_growth})")
        if problems:
            sys.exit("soak check failed: " + "; ".join(problems))
        print(f"soak check passed: every frame accounted for, RSS grew {growth:.1f} MiB")
    if a.svg:
        svg(samples, a.svg, f"teabud replay --loop {a.loop}{' --fps %g' % a.fps if a.fps else ''}: resident memory")
        print(f"wrote {a.svg}")


if __name__ == "__main__":
    main()
