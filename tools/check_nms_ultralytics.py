#!/usr/bin/env python3
"""teabud's decoding against the real ultralytics code (by hand: needs torch, yolov5, ultralytics).

CI checks teabud's boxes against a NumPy re-implementation of ultralytics'
non_max_suppression (tools/crosscheck_onnxruntime.py). This closes the loop: tract's raw
output (`teabud detect --raw-output`) through the packages' own non_max_suppression
(yolov5.utils.general for the YOLOv5 layout, ultralytics.utils.nms for YOLOv8) and
scale_boxes, against teabud's final boxes.

    python3 tools/check_nms_ultralytics.py target/release/teabud MODEL.onnx IMAGE.png [--conf 0.25]
"""
import argparse
import json
import subprocess
import tempfile
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch

warnings.filterwarnings("ignore")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("teabud")
    p.add_argument("model")
    p.add_argument("image")
    p.add_argument("--conf", type=float, default=0.25)
    p.add_argument("--iou", type=float, default=0.45)
    a = p.parse_args()
    shape = [d.dim_value for d in onnx.load(a.model).graph.output[0].type.tensor_type.shape.dim]
    in_shape = [d.dim_value for d in onnx.load(a.model).graph.input[0].type.tensor_type.shape.dim]
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "out.f32"
        r = subprocess.run([a.teabud, "detect", a.model, a.image, "--json", "--conf", str(a.conf),
                            "--iou", str(a.iou), "--raw-output", str(raw)], check=True, capture_output=True, text=True)
        mine = json.loads(r.stdout)["detections"]
        y = torch.from_numpy(np.fromfile(raw, dtype="<f4").reshape(shape))
    from PIL import Image
    w, h = Image.open(a.image).size
    v5 = shape[2] < shape[1]  # [1, N, 5+nc] vs [1, 4+nc, N]
    if v5:
        from yolov5.utils.general import non_max_suppression, scale_boxes
        det = non_max_suppression(y, a.conf, a.iou, max_det=300)[0]
    else:
        from ultralytics.utils.nms import non_max_suppression
        from ultralytics.utils.ops import scale_boxes
        det = non_max_suppression(y, a.conf, a.iou, max_det=300)[0]
    det[:, :4] = scale_boxes(in_shape[2:], det[:, :4], (h, w))
    ref = det.numpy()
    print(f"{Path(a.model).name} ({'YOLOv5' if v5 else 'YOLOv8'} layout): ultralytics {len(ref)} boxes, teabud {len(mine)}")
    if len(ref) != len(mine):
        for d, r in list(zip(mine, ref))[:5]:
            print("teabud", d["class_id"], round(d["score"], 5), [round(x, 1) for x in d["box"]], "| ultralytics", np.round(r, 5).tolist())
    assert len(ref) == len(mine), "different numbers of boxes"
    worst = 0.0
    for d, r in zip(mine, ref):
        assert d["class_id"] == int(r[5]), (d, r)
        worst = max(worst, float(np.abs(np.array(d["box"]) - r[:4]).max()), abs(d["score"] - float(r[4])))
    print(f"same boxes in the same order; largest difference {worst:.2e} (px or score)")
    assert worst < 1e-3, worst


if __name__ == "__main__":
    main()
