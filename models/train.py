#!/usr/bin/env python3
"""Train and export teabud's detectors (run by hand; PyTorch and training stay out of CI).

    python models/train.py real OUT_DIR [--select-share 0.1] [--polygons]   # tea-shoot, split by source
    python models/train.py synth SIM_DIR OUT_DIR   # domain-randomized copy of `teabud synth dataset`
    python models/train.py mix OUT_DIR --real REAL_DIR --synth SYNTH_DIR [--synth ..]   # one data.yaml
    python models/train.py fit --cfg models/yolov5n-cam-bifpn-ghost.yaml --data DIR/data.yaml \
        --name NAME [--epochs 60] [--img 320] [--batch 16] [--nbs 64] [--project RUNS]
        # resumes PROJECT/NAME/weights/last.pt when it exists (stopped runs go on), --restart not to
    python models/train.py val RUNS/NAME/weights/best.pt DATA/data.yaml [--img 640] [--task test]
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
    put in its place first (``offline_font``);
  * Pillow >= 10 has no ``FreeTypeFont.getsize`` (the trainer's box labels use it): given back
    from ``getbbox`` (``pillow_getsize``).
"""

import argparse
import os
import random
import shutil
import sys
import warnings
from pathlib import Path

warnings.filterwarnings("ignore")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
# The tea-shoot dataset's train split (images/, labels/): not in the repository. Set
# TEABUD_TEA_SHOOT to it, as .ci/run does; without it, a checkout beside the dataset is tried.
TEA_SHOOT = Path(
    os.environ.get("TEABUD_TEA_SHOOT")
    or HERE.parent.parent / "shared" / "datasets" / "tea-shoot" / "train"
)


def prepare_real(out, val_share=0.2, select_share=0.0, polygons=False, seed=0):
    """Polygons -> boxes (polygon extents), one class ``shoot`` (the set's four classes are not
    documented); the augmented copies of one source crop stay on one side of the split.

    The validation split (``val``, ``tests/fixtures/tea_shoot_val.txt``) is the same whatever
    the other options: it is what numbers are reported on. ``select_share`` of the sources
    go to ``select`` instead of ``train``: the split the trainer picks its best epoch on, so
    that the reported split plays no part in training. ``polygons`` keeps each shoot's
    polygon (clipped to the image) instead of its box: the trainer then rotates and scales
    the outline, not the box, and its copy-paste augmentation cuts shoots out along it."""
    out = Path(out)
    images = sorted((TEA_SHOOT / "images").glob("*.jpg"))
    sources = sorted({p.name.split(".rf.")[0] for p in images})
    random.Random(seed).shuffle(sources)
    n_val = round(len(sources) * val_share)
    val = set(sources[:n_val])
    select = set(sources[n_val : n_val + round(len(sources) * select_share)])
    counts = {"train": [0, 0], "select": [0, 0], "val": [0, 0]}
    for p in images:
        source = p.name.split(".rf.")[0]
        split = "val" if source in val else "select" if source in select else "train"
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
        shutil.copyfile(p, out / "images" / split / p.name)
        lines = []
        for row in (TEA_SHOOT / "labels" / (p.stem + ".txt")).read_text().split("\n"):
            v = row.split()
            if len(v) < 7:
                continue
            xs = [min(max(float(x), 0.0), 1.0) for x in v[1::2]]
            ys = [min(max(float(y), 0.0), 1.0) for y in v[2::2]]
            x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
            if x1 - x0 <= 0 or y1 - y0 <= 0:
                continue
            if polygons:
                lines.append("0 " + " ".join(f"{x:.6f} {y:.6f}" for x, y in zip(xs, ys)))
            else:
                lines.append(f"0 {(x0 + x1) / 2:.6f} {(y0 + y1) / 2:.6f} {x1 - x0:.6f} {y1 - y0:.6f}")
        (out / "labels" / split / (p.stem + ".txt")).write_text("\n".join(lines) + "\n")
        counts[split][0] += 1
        counts[split][1] += len(lines)
    sel = "images/select" if select else "images/val"
    (out / "data.yaml").write_text(
        f"path: {out.resolve()}\ntrain: images/train\nval: {sel}\ntest: images/val\nnc: 1\nnames: ['shoot']\n"
    )
    print(f"{len(sources)} sources, {len(val)} in val, {len(select)} in select; images/boxes: {counts}")


def randomize_synth(sim, out, seed=0):
    """Domain randomization of a ``teabud synth dataset`` output: each frame once, with a
    camera and a light drawn per frame, so that the renderer's own colours and its clean
    look are no cue. Per frame: a hue turn (+-0.08 of the wheel), saturation x0.5-1.4, a
    white balance (each channel x0.85-1.15), exposure x0.55-1.6 with a gamma 0.7-1.4, a
    vignette, a defocus blur (sigma 0-1.6 px) or a motion blur (3-9 px), sensor noise
    (sigma 0-10 grey levels, shot-like: more in bright pixels), and a JPEG round trip at
    quality 35-95. Boxes are written as four-corner polygons, so that every training label
    has an outline (the trainer's copy-paste needs one per label)."""
    import numpy as np
    from PIL import Image, ImageFilter

    sim, out = Path(sim), Path(out)
    rng = np.random.default_rng(seed)
    n = 0
    for split in ("train", "val"):
        src = sim / "images" / split
        if not src.is_dir():
            continue
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
        for p in sorted(src.glob("*.png")):
            im = Image.open(p).convert("HSV")
            hsv = np.asarray(im).astype(np.float32)
            hsv[..., 0] = (hsv[..., 0] + rng.uniform(-0.08, 0.08) * 255) % 255
            hsv[..., 1] = np.clip(hsv[..., 1] * rng.uniform(0.5, 1.4), 0, 255)
            rgb = np.asarray(Image.fromarray(hsv.astype(np.uint8), "HSV").convert("RGB")).astype(np.float32) / 255
            rgb *= rng.uniform(0.85, 1.15, size=3)
            rgb = np.clip(rgb * rng.uniform(0.55, 1.6), 0, 1) ** rng.uniform(0.7, 1.4)
            h, w = rgb.shape[:2]
            yy, xx = np.mgrid[0:h, 0:w]
            r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
            rgb *= (1 - rng.uniform(0, 0.35) * r2 / 2)[..., None]
            img = Image.fromarray((np.clip(rgb, 0, 1) * 255).astype(np.uint8))
            blur = rng.random()
            if blur < 0.4:
                img = img.filter(ImageFilter.GaussianBlur(rng.uniform(0.3, 1.6)))
            elif blur < 0.6:
                k = int(rng.integers(3, 10))
                kernel = np.zeros((k, k))
                kernel[k // 2] = 1
                angle = rng.uniform(0, 180)
                kimg = Image.fromarray((kernel * 255).astype(np.uint8)).rotate(angle)
                kk = np.asarray(kimg).astype(np.float32)
                kk /= max(kk.sum(), 1e-6)
                a = np.asarray(img).astype(np.float32)
                pad = k // 2
                ap = np.pad(a, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
                acc = np.zeros_like(a)
                for dy in range(k):
                    for dx in range(k):
                        if kk[dy, dx] > 0:
                            acc += kk[dy, dx] * ap[dy : dy + h, dx : dx + w]
                img = Image.fromarray(np.clip(acc, 0, 255).astype(np.uint8))
            a = np.asarray(img).astype(np.float32)
            sigma = rng.uniform(0, 10)
            a += rng.normal(0, 1, a.shape) * sigma * np.sqrt(0.3 + a / 255)
            img = Image.fromarray(np.clip(a, 0, 255).astype(np.uint8))
            dst = out / "images" / split / (p.stem + ".jpg")
            img.save(dst, quality=int(rng.integers(35, 96)))
            lines = []
            for row in (sim / "labels" / split / (p.stem + ".txt")).read_text().split("\n"):
                v = row.split()
                if len(v) != 5:
                    continue
                cx, cy, bw, bh = (float(x) for x in v[1:])
                x0, y0, x1, y1 = cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2
                lines.append(f"0 {x0:.6f} {y0:.6f} {x1:.6f} {y0:.6f} {x1:.6f} {y1:.6f} {x0:.6f} {y1:.6f}")
            (out / "labels" / split / (p.stem + ".txt")).write_text("\n".join(lines) + "\n")
            n += 1
    print(f"{n} randomized frames in {out}")


def mix(out, real, synth, real_repeat=1):
    """A data.yaml training on the real photos and the randomized synthetic sets together,
    picking its best epoch on the real photos' ``select`` split; ``test`` is the real ``val``
    split the numbers are reported on. ``real_repeat`` lists the real photos that many times
    (the trainer then draws each that much more often), so that the photos the detector
    must work on are not outnumbered by rendered frames."""
    real, out = Path(real).resolve(), Path(out)
    # The trainer keys its images by path, so a repeat is a directory of links under other
    # names: images/train_repeatK and labels/train_repeatK.
    splits = [f"{real}/images/train"]
    for k in range(2, real_repeat + 1):
        for kind in ("images", "labels"):
            d = real / kind / f"train_repeat{k}"
            d.mkdir(parents=True, exist_ok=True)
            for f in (real / kind / "train").iterdir():
                if f.suffix != ".cache" and not (d / f.name).exists():
                    (d / f.name).symlink_to(f)
        splits.append(f"{real}/images/train_repeat{k}")
    splits += [f"{Path(s).resolve()}/images/train" for s in synth]
    train = ", ".join(splits)
    out.mkdir(parents=True, exist_ok=True)
    (out / "data.yaml").write_text(
        f"train: [{train}]\nval: {real}/images/select\n"
        f"test: {real}/images/val\nnc: 1\nnames: ['shoot']\n"
    )
    print(out / "data.yaml")


def offline_font():
    """yolov5 fetches Arial.ttf into the Ultralytics config dir for its plots; give it a local
    font under that name so training works offline."""
    import matplotlib

    target = Path.home() / ".config" / "Ultralytics" / "Arial.ttf"
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(matplotlib.__file__).parent / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf", target)


def pillow_getsize():
    """yolov5 7.0.14 labels its plotted boxes with FreeTypeFont.getsize, which Pillow 10
    removed: the same width and height from getbbox."""
    from PIL import ImageFont

    if not hasattr(ImageFont.FreeTypeFont, "getsize"):
        def getsize(self, text):
            left, top, right, bottom = self.getbbox(text)
            return right - left, bottom - top

        ImageFont.FreeTypeFont.getsize = getsize


def fit(a):
    import numpy as np

    import teabud_modules

    if not hasattr(np, "trapz"):
        np.trapz = np.trapezoid
    import os

    os.environ.setdefault("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    offline_font()
    pillow_getsize()

    teabud_modules.register()
    import torch

    if a.frozen_bn:
        freeze_batchnorm()
    train = trainer(a.nbs)
    torch.set_num_threads(a.threads)
    last = Path(a.project) / a.name / "weights" / "last.pt"
    if last.exists() and not a.restart:
        # Resume where the run stopped: the optimizer, EMA and schedule come from last.pt,
        # the options from the run's opt.yaml.
        print(f"resuming {last}")
        train.run(resume=str(last), workers=a.workers)
        return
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


def validate(a):
    """The trainer's own validation (yolov5 ``val.py``) of a checkpoint on a data.yaml split,
    for setting beside ``teabud eval-detect`` on the same images."""
    import os

    import numpy as np

    import teabud_modules

    if not hasattr(np, "trapz"):
        np.trapz = np.trapezoid
    os.environ.setdefault("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    teabud_modules.register()
    import tempfile

    import torch
    from yolov5 import val

    torch.set_num_threads(a.threads)
    weights = a.weights
    ckpt = torch.load(weights, map_location="cpu", weights_only=False)
    model = ckpt.get("ema") or ckpt["model"]
    if not hasattr(model, "nc"):
        # A checkpoint rebuilt by from_onnx.py lacks the attributes the loader reads.
        model.nc, model.names = 1, {0: a.names}
        weights = str(Path(tempfile.mkdtemp()) / "with-nc.pt")
        torch.save(ckpt, weights)
    (mp, mr, map50, map_, *_), *_ = val.run(
        data=str(Path(a.data).resolve()), weights=weights, imgsz=a.img, batch_size=8, task=a.task,
        device="cpu", workers=0, plots=False, verbose=False, project=tempfile.mkdtemp(), name="val",
    )
    print(f"yolov5 val ({a.task}, {a.img}): P {mp:.3f} R {mr:.3f} mAP50 {map50:.3f} mAP50-95 {map_:.3f}")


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
    r.add_argument("--select-share", type=float, default=0.0,
                   help="share of the source crops held out of training to pick the best epoch on")
    r.add_argument("--polygons", action="store_true", help="keep the polygons (copy-paste, rotation)")
    y = sub.add_parser("synth")
    y.add_argument("sim", help="a `teabud synth dataset` directory")
    y.add_argument("out")
    y.add_argument("--seed", type=int, default=0)
    m = sub.add_parser("mix")
    m.add_argument("out")
    m.add_argument("--real", required=True)
    m.add_argument("--synth", action="append", required=True, help="a `train.py synth` directory (repeatable)")
    m.add_argument("--real-repeat", type=int, default=1, help="list the real photos this many times")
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
    f.add_argument("--restart", action="store_true",
                   help="start afresh even if PROJECT/NAME/weights/last.pt exists (default: resume it)")
    v = sub.add_parser("val")
    v.add_argument("weights")
    v.add_argument("data")
    v.add_argument("--img", type=int, default=640)
    v.add_argument("--task", default="test", help="the data.yaml split: test (the reported one), val, train")
    v.add_argument("--names", default="shoot", help="class name for a checkpoint without names")
    v.add_argument("--threads", type=int, default=2)
    e = sub.add_parser("export")
    e.add_argument("weights")
    e.add_argument("out")
    e.add_argument("--img", type=int, nargs="+", default=[320], metavar="S | H W",
                   help="input size: S x S, or H x W (multiples of 32; 288 352 for a 4:3 frame)")
    e.add_argument("--names", default="")
    a = p.parse_args()
    if a.cmd == "real":
        prepare_real(a.out, select_share=a.select_share, polygons=a.polygons)
    elif a.cmd == "synth":
        randomize_synth(a.sim, a.out, a.seed)
    elif a.cmd == "mix":
        mix(a.out, a.real, a.synth, a.real_repeat)
    elif a.cmd == "fit":
        fit(a)
    elif a.cmd == "val":
        validate(a)
    else:
        export(a)


if __name__ == "__main__":
    main()
