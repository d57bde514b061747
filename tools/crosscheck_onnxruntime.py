#!/usr/bin/env python3
"""teabud's detector against onnxruntime and a reference decode (CI runs it).

For each model in tests/fixtures/models/ (YOLOv8 and YOLOv5 layouts, exported by
tools/export_yolo_models.py) and the shipped default (a 352 x 288 input, so a letterbox that
pads rows but no columns), and two images, `teabud detect --raw-input --raw-output --json`
gives the letterboxed tensor, tract's raw output and the final boxes. onnxruntime runs the
same tensor: the raw outputs must agree within 1e-4 + 1e-6 of their largest. A NumPy decode
with the semantics of ultralytics' non_max_suppression (single label, class offsets of 7680,
torchvision NMS: drop IoU > thres, max_det 300; YOLOv5: objectness filter, score = obj *
cls) on onnxruntime's output, mapped back as ultralytics' scale_boxes does, must give the
same boxes.

usage: python3 tools/crosscheck_onnxruntime.py [path/to/teabud]
"""
import json
import pathlib
import subprocess
import sys
import tempfile

import numpy as np
import onnxruntime as ort

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from crosscheck_open3d import ROOT, teabud_binary  # noqa: E402


def reference_decode(y, conf, iou, v5):
    p = y[0] if v5 else y[0].T  # rows: cx cy w h [obj] classes
    if v5:
        p = p[p[:, 4] > conf]
        cls = p[:, 5:] * p[:, 4:5]
    else:
        cls = p[:, 4:]
    score, j = cls.max(1), cls.argmax(1)
    keep = score > conf
    p, score, j = p[keep], score[keep], j[keep]
    box = np.stack([p[:, 0] - p[:, 2] / 2, p[:, 1] - p[:, 3] / 2, p[:, 0] + p[:, 2] / 2, p[:, 1] + p[:, 3] / 2], 1)
    order = np.argsort(-score, kind="stable")[:30000]
    box, score, j = box[order], score[order], j[order]
    off = box + (j[:, None] * 7680.0)
    area = (off[:, 2] - off[:, 0]) * (off[:, 3] - off[:, 1])
    alive = np.ones(len(box), bool)
    out = []
    for i in range(len(box)):
        if not alive[i]:
            continue
        out.append(i)
        if len(out) == 300:
            break
        xx1 = np.maximum(off[i, 0], off[:, 0]); yy1 = np.maximum(off[i, 1], off[:, 1])
        xx2 = np.minimum(off[i, 2], off[:, 2]); yy2 = np.minimum(off[i, 3], off[:, 3])
        inter = np.clip(xx2 - xx1, 0, None) * np.clip(yy2 - yy1, 0, None)
        ious = inter / (area[i] + area - inter)
        alive &= ~(ious > iou)
        alive[i] = False
    return box[out], score[out], j[out]


def letterbox_back(box, img_w, img_h, in_w, in_h):
    r = min(in_h / img_h, in_w / img_w)
    sw, sh = round(img_w * r), round(img_h * r)
    left, top = round((in_w - sw) / 2 - 0.1), round((in_h - sh) / 2 - 0.1)
    b = box.copy()
    b[:, [0, 2]] = np.clip((b[:, [0, 2]] - left) / np.float32(r), 0, img_w)
    b[:, [1, 3]] = np.clip((b[:, [1, 3]] - top) / np.float32(r), 0, img_h)
    return b


def main():
    exe = sys.argv[1] if len(sys.argv) > 1 else teabud_binary()
    models = sorted((ROOT / "tests/fixtures/models").glob("*.onnx")) + [ROOT / "models/yolov5n-cbg-sim-352x288.onnx"]
    images = [ROOT / "samples/field/000000.color.png", ROOT / "samples/field/000002.color.png"]
    failures = 0
    iou = 0.45
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        for model in models:
            # Random weights score low: a low threshold keeps enough boxes to test NMS on. The
            # trained model's own threshold keeps its boxes clear of near-ties in score.
            conf = 0.25 if model.parent.name == "models" else 1e-4
            sess = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
            sess_opts = sess.get_inputs()[0]
            _, _, in_h, in_w = sess_opts.shape
            for image in images:
                raw_in, raw_out = tmp / "in.bin", tmp / "out.bin"
                res = subprocess.run([exe, "detect", model, image, "--json", "--conf", str(conf), "--iou", str(iou),
                                      "--raw-input", raw_in, "--raw-output", raw_out], check=True, capture_output=True, text=True)
                ours = json.loads(res.stdout)["detections"]
                x = np.fromfile(raw_in, dtype="<f4").reshape(1, 3, in_h, in_w)
                y = sess.run(None, {sess_opts.name: x})[0]
                tract = np.fromfile(raw_out, dtype="<f4").reshape(y.shape)
                diff = float(np.abs(y - tract).max())
                v5 = y.shape[2] < y.shape[1]
                box, score, j = reference_decode(y, conf, iou, v5)
                from PIL import Image  # noqa: PLC0415 (only here: pillow is light)
                w, h = Image.open(image).size
                box = letterbox_back(box, w, h, in_w, in_h)
                same = len(ours) == len(box) and all(
                    d["class_id"] == int(c) and abs(d["score"] - float(s)) < 1e-5 and np.allclose(d["box"], b, atol=1e-3)
                    for d, b, s, c in zip(ours, box, score, j))
                # Outputs are network-input pixels: the f32 sums of tract and onnxruntime agree
                # to a few ulps of the largest.
                ok = diff <= 1e-4 + 1e-6 * float(np.abs(y).max()) and same
                failures += not ok
                print(f"{'ok  ' if ok else 'FAIL'} {model.name:28} {image.name}: output {list(y.shape)}, max |tract - onnxruntime| = {diff:.2e}, "
                      f"{len(ours)} boxes, reference {len(box)}, equal: {same}")
    print(f"\n{failures} difference(s)")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
