#!/usr/bin/env python3
"""Exports YOLO models to ONNX for teabud's detector tests and benchmarks (run by hand; needs
PyTorch and the `ultralytics` and `yolov5` packages, which stay out of CI).

  tiny   tests/fixtures/models/yolov8t_160.onnx, yolov5t_160.onnx: the YOLOv8 and YOLOv5
         architectures at width multiple 1/16, one class `bl1`, 160 x 160 input, random
         (seeded) weights: small enough to commit, both output layouts, for the tract vs
         onnxruntime cross-check in CI.
  bench  OUT/yolov5n_{320,640}.onnx, yolov8n_{320,640}.onnx, and the paper's improved
         YOLOv5 at its published size (models/yolov5l-cam-bifpn-ghost.yaml) and at the n edge
         size, paper_{320,640}.onnx, yolov5n-cbg_{320,640}.onnx, random weights, one
         class, for tools/bench_detect.py (not committed).

usage: python3 tools/export_yolo_models.py tiny
       python3 tools/export_yolo_models.py bench OUT_DIR

Package snags (today): yolov5 needs setuptools<81; torch >= 2.6 loads old checkpoints only
with weights_only=False (not needed here: no checkpoints); torch.onnx.export needs
dynamo=False for these models.
"""
import pathlib
import shutil
import sys
import tempfile

import onnx
import torch
import yaml

ROOT = pathlib.Path(__file__).resolve().parent.parent
TINY = ROOT / "tests" / "fixtures" / "models"


def add_names(path, names):
    m = onnx.load(path)
    for p in list(m.metadata_props):
        if p.key == "names":
            m.metadata_props.remove(p)
    e = m.metadata_props.add()
    e.key, e.value = "names", str({i: n for i, n in enumerate(names)})
    onnx.save(m, path)


def export_v8(cfg_name, scale, nc, names, imgsz, out):
    from ultralytics import YOLO
    import ultralytics
    base = pathlib.Path(ultralytics.__file__).parent / "cfg" / "models" / "v8" / "yolov8.yaml"
    cfg = yaml.safe_load(base.read_text())
    cfg["nc"] = nc
    cfg["scales"] = {cfg_name[-1]: scale}  # ultralytics takes the scale from the file name
    with tempfile.TemporaryDirectory() as tmp:
        y = pathlib.Path(tmp) / f"{cfg_name}.yaml"
        y.write_text(yaml.safe_dump(cfg))
        torch.manual_seed(0)
        model = YOLO(str(y))
        model.model.names = {i: n for i, n in enumerate(names)}
        f = model.export(format="onnx", imgsz=imgsz, opset=12, simplify=False, dynamic=False)
        shutil.move(f, out)
    add_names(out, names)


def export_v5(cfg_name, depth, width, nc, names, imgsz, out):
    import yolov5
    from yolov5.models.yolo import Model
    base = pathlib.Path(yolov5.__file__).parent / "models" / "yolov5n.yaml"
    cfg = yaml.safe_load(base.read_text())
    cfg["nc"], cfg["depth_multiple"], cfg["width_multiple"] = nc, depth, width
    torch.manual_seed(0)
    model = Model(cfg).eval()
    model.model[-1].export = True
    x = torch.zeros(1, 3, imgsz, imgsz)
    torch.onnx.export(model, x, out, opset_version=12, input_names=["images"], output_names=["output0"],
                      dynamo=False)
    add_names(out, names)


def export_cfg(cfg_path, nc, names, imgsz, out):
    sys.path.insert(0, str(ROOT / "models"))
    import teabud_modules
    teabud_modules.register()
    from yolov5.models.yolo import Model
    cfg = yaml.safe_load(pathlib.Path(cfg_path).read_text())
    cfg["nc"] = nc
    torch.manual_seed(0)
    model = Model(cfg).eval().fuse()
    model.model[-1].export = True
    x = torch.zeros(1, 3, imgsz, imgsz)
    torch.onnx.export(model, x, out, opset_version=12, input_names=["images"], output_names=["output0"],
                      dynamo=False)
    add_names(out, names)


def main():
    what = sys.argv[1] if len(sys.argv) > 1 else "tiny"
    if what == "tiny":
        TINY.mkdir(parents=True, exist_ok=True)
        export_v8("yolov8t", [0.33, 0.0625, 1024], 1, ["bl1"], 160, str(TINY / "yolov8t_160.onnx"))
        export_v5("yolov5t", 0.33, 0.0625, 1, ["bl1"], 160, str(TINY / "yolov5t_160.onnx"))
    else:
        out = pathlib.Path(sys.argv[2])
        out.mkdir(parents=True, exist_ok=True)
        for s in (320, 640):
            export_v8("yolov8n", [0.33, 0.25, 1024], 1, ["bl1"], s, str(out / f"yolov8n_{s}.onnx"))
            export_v5("yolov5n", 0.33, 0.25, 1, ["bl1"], s, str(out / f"yolov5n_{s}.onnx"))
            export_cfg(ROOT / "models" / "yolov5l-cam-bifpn-ghost.yaml", 1, ["bl1"], s, str(out / f"paper_{s}.onnx"))
            export_cfg(ROOT / "models" / "yolov5n-cam-bifpn-ghost.yaml", 1, ["bl1"], s, str(out / f"yolov5n-cbg_{s}.onnx"))
    print("done")


if __name__ == "__main__":
    main()
