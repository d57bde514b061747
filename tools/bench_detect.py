#!/usr/bin/env python3
"""Detector latency: tract (teabud) against onnxruntime on the same model and input.

    python3 tools/export_yolo_models.py bench /tmp/bench-models      # torch, by hand
    cargo build --release && cargo build --release --features multithread --target-dir target/mt
    python3 tools/bench_detect.py /tmp/bench-models --image samples/field/000000.color.png \\
        --teabud target/release/teabud --teabud-mt target/mt/release/teabud [--runs 30]

For every *.onnx in the directory: the letterboxed input tensor teabud builds (its
`--raw-input`), then the median of `--runs` inferences of that tensor with onnxruntime (one
intra-op thread, sequential execution, all graph optimisations), with tract on one thread
(`teabud detect --repeat`), and with tract's multithread-mm executor on 2 threads. Prints a
markdown table with the tract / onnxruntime ratio.
"""
import argparse
import json
import pathlib
import statistics
import subprocess
import tempfile
import time

import numpy as np
import onnxruntime as ort


def tract(binary, model, image, runs, threads):
    out = subprocess.run(
        [binary, "detect", str(model), str(image), "--json", "--repeat", str(runs), "--threads", str(threads)],
        check=True, capture_output=True, text=True,
    )
    return json.loads(out.stdout)["timing"]["inference_ms_median"]


def onnxruntime(model, tensor, runs):
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    s = ort.InferenceSession(str(model), so, providers=["CPUExecutionProvider"])
    name = s.get_inputs()[0].name
    s.run(None, {name: tensor})
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        s.run(None, {name: tensor})
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("models")
    p.add_argument("--image", required=True)
    p.add_argument("--teabud", default="target/release/teabud")
    p.add_argument("--teabud-mt", default=None)
    p.add_argument("--runs", type=int, default=30)
    a = p.parse_args()
    rows = []
    for model in sorted(pathlib.Path(a.models).glob("*.onnx")):
        shape = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"]).get_inputs()[0].shape
        with tempfile.TemporaryDirectory() as tmp:
            raw = pathlib.Path(tmp) / "input.f32"
            subprocess.run([a.teabud, "detect", str(model), a.image, "--raw-input", str(raw)],
                           check=True, capture_output=True)
            tensor = np.fromfile(raw, dtype="<f4").reshape(shape)
        o = onnxruntime(model, tensor, a.runs)
        t1 = tract(a.teabud, model, a.image, a.runs, 1)
        t2 = tract(a.teabud_mt, model, a.image, a.runs, 2) if a.teabud_mt else float("nan")
        rows.append((model.stem, o, t1, t2))
        print(f"{model.stem}: onnxruntime {o:.2f} ms, tract {t1:.2f} ms, tract x2 {t2:.2f} ms", flush=True)
    print("\n| model | onnxruntime 1 thread (ms) | tract 1 thread (ms) | tract / onnxruntime | tract multithread-mm 2 threads (ms) |")
    print("|---|---|---|---|---|")
    for name, o, t1, t2 in rows:
        print(f"| {name} | {o:.2f} | {t1:.2f} | {t1 / o:.2f} | {t2:.2f} |")


if __name__ == "__main__":
    main()
