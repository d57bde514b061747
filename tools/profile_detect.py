#!/usr/bin/env python3
"""Where tract's inference time goes: `perf record` of `teabud detect --repeat`, grouped.

    python3 tools/profile_detect.py target/release/teabud MODEL.onnx [MODEL.onnx ..] \\
        --image samples/field/000000.color.png [--runs 15]

Needs `perf` (linux-perf). For each model: the share of samples in tract's matrix-product
kernels, in building their inputs (im2col patches and panel packing), in activations and
other element-wise kernels, in memory traffic (memcpy/memset, and the kernel's page faults and
unmapping of tensors allocated afresh each run), in teabud's letterbox, and the rest; with the inference median it gives milliseconds per group.
This is the evidence behind docs/measurements.md's account of the tract / onnxruntime gap.
"""
import argparse
import collections
import json
import pathlib
import re
import subprocess
import tempfile

GROUPS = [
    ("matrix products (mmm kernels)", re.compile(r"_mmm_|mmm_f32|mmm_f16|MatMatMulImpl")),
    ("im2col and packing", re.compile(r"im2col|panel_bytes|pack_|PackedFormat|Patcher|patch")),
    ("activations, element-wise", re.compile(r"silu|sigmoid|tanh|exp|binary|unicast|element|mul_by|add_")),
    # Kernel time here is the page faults and unmapping of tensors allocated afresh per run.
    ("memory: copy, set, kernel", re.compile(r"^\[k\]|memmove|memcpy|memset|alloc|free|munmap|mmap")),
    ("letterbox (teabud)", re.compile(r"letterbox")),
]


def profile(binary, model, image, runs):
    with tempfile.TemporaryDirectory() as d:
        data = pathlib.Path(d) / "perf.data"
        out = subprocess.run(
            ["perf", "record", "-q", "-o", str(data), binary, "detect", str(model), str(image),
             "--json", "--repeat", str(runs)],
            check=True, capture_output=True, text=True,
        )
        timing = json.loads(out.stdout)["timing"]
        rep = subprocess.run(
            ["perf", "report", "-i", str(data), "--no-children", "--sort", "symbol", "--stdio",
             "--percent-limit", "0"],
            check=True, capture_output=True, text=True,
        ).stdout
    shares = collections.Counter()
    for line in rep.splitlines():
        m = re.match(r"\s+([0-9.]+)%\s+(\[[.k]\]\s+.*)", line)
        if not m:
            continue
        pct, sym = float(m.group(1)), m.group(2)
        for name, pat in GROUPS:
            if pat.search(sym):
                shares[name] += pct
                break
        else:
            shares["other"] += pct
    return timing, shares


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("teabud")
    ap.add_argument("models", nargs="+")
    ap.add_argument("--image", required=True)
    ap.add_argument("--runs", type=int, default=15)
    a = ap.parse_args()
    names = [g[0] for g in GROUPS] + ["other"]
    print("| model | inference median (ms) | " + " | ".join(names) + " |")
    print("|---|---|" + "---|" * len(names))
    for model in a.models:
        timing, shares = profile(a.teabud, model, a.image, a.runs)
        ms = timing["inference_ms_median"]
        total = sum(shares.values()) or 1.0
        cells = [f"{shares[n] / total * 100:.0f} % ({shares[n] / total * ms:.1f} ms)" for n in names]
        print(f"| {pathlib.Path(model).stem} | {ms:.1f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
