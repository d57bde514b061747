#!/usr/bin/env python3
"""Train and export teabud's detectors (run by hand; PyTorch and training stay out of CI).

    python models/train.py real OUT_DIR            # tea-shoot polygons -> YOLO boxes, split by source
    python models/train.py fit --cfg models/yolov5n-cam-bifpn-ghost.yaml --data DIR/data.yaml \
        --name NAME [--epochs 60] [--img 320] [--batch 16] [--nbs 64] [--project RUNS]
    python models/train.py export RUNS/NAME/weights/best.pt models/NAME.onnx --img 288 352 --names shoot

From scratch: no downloaded weights (``weights=''``), the yolov5 PyPI package's trainer on the
CPU, hyperparameters ``models/hyp.paper.yaml`` (the paper's augmentation where the trainer has a
knob). Workarounds the packages need today (December 2026):
  * yolov5 7.0.14 imports pkg_resources: ``pip install 'setuptools<81'``;
  * torch >= 2.6 loads the trainer's own checkpoints only with ``weights_only=False``: the
    trainer's final validation of best.pt fails without ``TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD=1``
    (set by ``fit``), and ``export`` passes ``weights_only=False``;
  * ``torch.onnx.export`` needs ``dynamo=False`` for YOLO models (the new exporter fails on the
    anchor grid code);
  * the custom modules must be registered before the trainer builds the model (teabud_modules);
  * numpy >= 2.4 has no ``np.trapz`` (the trainer's mAP uses it): aliased to ``np.trapezoid``;
  * the trainer downloads Arial.ttf for its plots (no internet here): matplotlib's DejaVuSans is
    put in its place first (``offline_font``).
"""

import argparse
import random
import shutil
import sys
import warnings
from pathlib import Path

warnings.filterwarnings("ignore")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
TEA_SHOOT = HERE.parent.parent / "shared" / "datasets" / "tea-shoot" / "train"


def prepare_real(out, val_share=0.2, seed=0):
    """Polygons -> boxes (polygon extents), one class ``shoot`` (the set's four classes are not
    documented); the augmented copies of one source crop stay on one side of the split."""
    out = Path(out)
    images = sorted((TEA_SHOOT / "images").glob("*.jpg"))
    sources = sorted({p.name.split(".rf.")[0] for p in images})
    random.Random(seed).shuffle(sources)
    val = set(sources[: round(len(sources) * val_share)])
    counts = {"train": [0, 0], "val": [0, 0]}
    for p in images:
        split = "val" if p.name.split(".rf.")[0] in val else "train"
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
        shutil.copyfile(p, out / "images" / split / p.name)
        lines = []
        for row in (TEA_SHOOT / "labels" / (p.stem + ".txt")).read_text().split("\n"):
            v = row.split()
            if len(v) < 7:
                continue
            xs = [float(x) for x in v[1::2]]
            ys = [float(y) for y in v[2::2]]
            x0, x1 = max(min(xs), 0.0), min(max(xs), 1.0)
            y0, y1 = max(min(ys), 0.0), min(max(ys), 1.0)
            if x1 - x0 <= 0 or y1 - y0 <= 0:
                continue
            lines.append(f"0 {(x0 + x1) / 2:.6f} {(y0 + y1) / 2:.6f} {x1 - x0:.6f} {y1 - y0:.6f}")
        (out / "labels" / split / (p.stem + ".txt")).write_text("\n".join(lines) + "\n")
        counts[split][0] += 1
        counts[split][1] += len(lines)
    (out / "data.yaml").write_text(
        f"path: {out.resolve()}\ntrain: images/train\nval: images/val\nnc: 1\nnames: ['shoot']\n"
    )
    print(f"{len(sources)} sources, {len(val)} in val; images/boxes: train {counts['train']}, val {counts['val']}")


def offline_font():
    """yolov5 fetches Arial.ttf into the Ultralytics config dir for its plots; give it a local
    font under that name so training works offline."""
    import matplotlib

    target = Path.home() / ".config" / "Ultralytics" / "Arial.ttf"
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(matplotlib.__file__).parent / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf", target)


def fit(a):
    import numpy as np

    import teabud_modules

    if not hasattr(np, "trapz"):
        np.trapz = np.trapezoid
    import os

    os.environ.setdefault("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    offline_font()

    teabud_modules.register()
    import torch

    if a.frozen_bn:
        freeze_batchnorm()
    train = trainer(a.nbs)
    torch.set_num_threads(a.threads)
    train.run(
        cfg=str(Path(a.cfg).resolve()), data=str(Path(a.data).resolve()), hyp=str(Path(a.hyp).resolve()),
        weights=a.weights, epochs=a.epochs, batch_size=a.batch, imgsz=a.img, device="cpu", workers=a.workers,
        project=a.project, name=a.name, exist_ok=True, seed=a.seed, noplots=False, patience=1000,
    )


def freeze_batchnorm():
    """Every BatchNorm stays in eval mode when the trainer calls ``model.train()``: it
    normalises with its running statistics, which no batch changes, and only its scale and
    shift learn. For fine-tuning a checkpoint rebuilt from an export (``from_onnx.py``),
    whose statistics come from a calibration: in training mode the first mosaic batches
    would replace them and change every layer of the trained detector at once."""
    from torch.nn.modules.batchnorm import _BatchNorm

    train = _BatchNorm.train
    # Module.train reaches every BatchNorm through this override, whatever mode it passes.
    _BatchNorm.train = lambda self, mode=True: train(self, False)


def trainer(nbs):
    """The yolov5 trainer, with its nominal batch size set to ``nbs``.

    The trainer hard-codes ``nbs = 64``: it accumulates gradients over 64 images before each
    optimizer step. On 351 training images that is ~5 steps an epoch, far too few for a model
    from random weights in the epochs a CPU affords; ``--nbs 16`` steps after every batch of 16.
    There is no knob for it, so the module is re-executed with that one line changed."""
    import types

    from yolov5 import train

    if nbs == 64:
        return train
    path = Path(train.__file__)
    src = path.read_text()
    line = "nbs = 64  # nominal batch size"
    if line not in src:
        raise SystemExit(f"{path}: no '{line}' line; this yolov5 version needs another --nbs patch")
    mod = types.ModuleType("yolov5.train")
    mod.__file__ = str(path)
    exec(compile(src.replace(line, f"nbs = {nbs}  # teabud --nbs"), str(path), "exec"), mod.__dict__)
    return mod


def export(a):
    import onnx
    import torch

    import teabud_modules

    teabud_modules.register()
    ckpt = torch.load(a.weights, map_location="cpu", weights_only=False)
    model = (ckpt.get("ema") or ckpt["model"]).float().fuse().eval()
    for m in model.modules():
        if type(m).__name__ == "Detect":
            m.export = True
    names = a.names.split(",") if a.names else list(model.names.values() if isinstance(model.names, dict) else model.names)
    h, w = (a.img * 2)[:2]  # S, or H W
    x = torch.zeros(1, 3, h, w)
    torch.onnx.export(model, x, a.out, opset_version=12, input_names=["images"], output_names=["output0"],
                      dynamo=False)
    m = onnx.load(a.out)
    for key, value in (("names", str({i: n for i, n in enumerate(names)})), ("stride", str(int(model.stride.max())))):
        e = m.metadata_props.add()
        e.key, e.value = key, value
    onnx.save(m, a.out)
    print(f"{a.out}: input 1x3x{h}x{w}, names {names}")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("real")
    r.add_argument("out")
    f = sub.add_parser("fit")
    f.add_argument("--cfg", required=True)
    f.add_argument("--data", required=True)
    f.add_argument("--name", required=True)
    f.add_argument("--weights", default="", help="start from this checkpoint (fine-tuning); default: from scratch")
    f.add_argument("--hyp", default=str(HERE / "hyp.paper.yaml"),
                   help="hyperparameters; models/hyp.finetune.yaml with --weights")
    f.add_argument("--epochs", type=int, default=60)
    f.add_argument("--img", type=int, default=320)
    f.add_argument("--batch", type=int, default=16)
    f.add_argument("--workers", type=int, default=2)
    f.add_argument("--threads", type=int, default=2)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--nbs", type=int, default=64, help="nominal batch size: images per optimizer step")
    f.add_argument("--frozen-bn", action="store_true",
                   help="BatchNorm statistics fixed (fine-tuning a checkpoint from from_onnx.py)")
    f.add_argument("--project", default=str(Path.home() / ".cache" / "teabud" / "runs"))
    e = sub.add_parser("export")
    e.add_argument("weights")
    e.add_argument("out")
    e.add_argument("--img", type=int, nargs="+", default=[320], metavar="S | H W",
                   help="input size: S x S, or H x W (multiples of 32; 288 352 for a 4:3 frame)")
    e.add_argument("--names", default="")
    a = p.parse_args()
    if a.cmd == "real":
        prepare_real(a.out)
    elif a.cmd == "fit":
        fit(a)
    else:
        export(a)


if __name__ == "__main__":
    main()
