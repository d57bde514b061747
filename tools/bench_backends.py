#!/usr/bin/env python3
"""The detector's two backends timed in one run: tract against onnxruntime, one thread each.

    cargo build --release --features onnxruntime
    ORT_DYLIB_PATH=.../onnxruntime/capi/libonnxruntime.so.1.32.0 \\
        python3 tools/bench_backends.py target/release/teabud MODEL.onnx.. [--runs 30] [--rounds 3]

For each model, `teabud detect MODEL IMAGE --repeat RUNS --json` with `--backend tract` and
`--backend onnxruntime`, alternated for ROUNDS rounds so that both see the same machine;
prints the median over rounds of each backend's median inference and whole detection
(letterbox, inference, decoding; one view), and their ratio, as a markdown table. Only the
ratios mean anything across machines.
"""
import argparse
import json
import statistics
import subprocess


def timing(binary, model, image, runs, backend):
    out = subprocess.run(
        [binary, "detect", model, image, "--json", "--repeat", str(runs), "--backend", backend],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    t = json.loads(out.stdout)["timing"]
    assert t["backend"] == backend, t
    return t["inference_ms_median"], t["detect_ms_median"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("teabud")
    ap.add_argument("models", nargs="+")
    ap.add_argument("--image", default="samples/field/000001.color.png")
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    print("| model | tract inference (ms) | onnxruntime inference (ms) | tract / onnxruntime | "
          "tract detection (ms) | onnxruntime detection (ms) | tract / onnxruntime |")
    print("|---|---|---|---|---|---|---|")
    for model in args.models:
        got = {"tract": [], "onnxruntime": []}
        for _ in range(args.rounds):
            for backend in got:
                got[backend].append(timing(args.teabud, model, args.image, args.runs, backend))
        med = {b: [statistics.median(t[i] for t in v) for i in (0, 1)] for b, v in got.items()}
        t, o = med["tract"], med["onnxruntime"]
        print(f"| `{model}` | {t[0]:.1f} | {o[0]:.1f} | {t[0] / o[0]:.2f} | "
              f"{t[1]:.1f} | {o[1]:.1f} | {t[1] / o[1]:.2f} |")


if __name__ == "__main__":
    main()
