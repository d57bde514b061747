"""A trainable yolov5 checkpoint from one of teabud's ONNX exports (its PyTorch checkpoint lost).

    python models/from_onnx.py models/yolov5n-cam-bifpn-ghost.yaml models/yolov5n-cbg-sim.onnx \
        DATA_DIR/images/train OUT.pt [--images 64] [--img 352]

An export folds each BatchNorm into the convolution before it. The model is rebuilt from its
yaml; the convolutions, in the order they run, take the export's weights (shapes must match
one for one), and the other named weights (BiFPN's fusion weights) take theirs by name.

A folded BatchNorm could come back as the identity, but in training mode a BatchNorm
normalises by the batch's own statistics, and the first step would then change every layer.
So the BatchNorms are calibrated: one pass over `--images` training images gives each
convolution's output mean m and deviation s per channel, and the BatchNorm gets running mean
m, running variance s^2 - eps, weight s and bias m + the folded bias. In eval mode it then
computes exactly the folded function. The trainer's mosaic batches still differ from the
calibration images (measured: one epoch of plain fine-tuning took sim2 val mAP50-95 from
~0.42 to 0.248), so fine-tune with `train.py fit --frozen-bn`, which keeps these statistics.

Checked before saving: the rebuilt model's decoded output equals onnxruntime's on the
export, on a random input, to 1e-3 (pixels). Needs torch, yolov5, onnx, onnxruntime.
"""

import argparse
import sys
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def letterbox(path, img):
    from PIL import Image

    im = Image.open(path).convert("RGB")
    r = img / max(im.size)
    im = im.resize((round(im.size[0] * r), round(im.size[1] * r)), Image.BILINEAR)
    canvas = Image.new("RGB", (img, img), (114, 114, 114))
    canvas.paste(im, ((img - im.size[0]) // 2, (img - im.size[1]) // 2))
    return torch.from_numpy(np.asarray(canvas, np.float32).transpose(2, 0, 1) / 255)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cfg")
    p.add_argument("onnx")
    p.add_argument("images", help="a directory of training images, for the BatchNorm calibration")
    p.add_argument("out")
    p.add_argument("--images", dest="n", type=int, default=64)
    p.add_argument("--img", type=int, default=352)
    a = p.parse_args()

    import teabud_modules

    teabud_modules.register()
    from yolov5.models.yolo import Model

    m = onnx.load(a.onnx)
    init = {i.name: numpy_helper.to_array(i) for i in m.graph.initializer}
    convs = [(init[n.input[1]], init[n.input[2]] if len(n.input) > 2 else None)
             for n in m.graph.node if n.op_type == "Conv"]
    names = eval(next(e.value for e in m.metadata_props if e.key == "names"))  # noqa: S307 (our own file)

    model = Model(a.cfg, ch=3, nc=len(names)).eval()
    model.names = [names[i] for i in sorted(names)]
    bn_of = {}
    for mod in model.modules():
        if hasattr(mod, "conv") and isinstance(getattr(mod, "bn", None), torch.nn.BatchNorm2d):
            bn_of[mod.conv] = mod.bn
        if hasattr(mod, "conv1") and isinstance(getattr(mod, "bn1", None), torch.nn.BatchNorm2d):
            bn_of[mod.conv1] = mod.bn1

    order = []
    hooks = [c.register_forward_hook(lambda c, i, o: order.append(c))
             for c in model.modules() if isinstance(c, torch.nn.Conv2d)]
    with torch.no_grad():
        model(torch.zeros(1, 3, 320, 320))
    for h in hooks:
        h.remove()
    if len(order) != len(convs):
        raise SystemExit(f"{a.cfg}: {len(order)} convolutions run, the export has {len(convs)}")
    folded = {}
    with torch.no_grad():
        for c, (w, b) in zip(order, convs):
            if tuple(c.weight.shape) != w.shape:
                raise SystemExit(f"convolution {len(folded)}: {tuple(c.weight.shape)} against the export's {w.shape}")
            c.weight.copy_(torch.from_numpy(w))
            b = torch.from_numpy(b) if b is not None else torch.zeros(w.shape[0])
            if c in bn_of:
                if c.bias is not None:
                    c.bias.zero_()
                bn = bn_of[c]
                bn.weight.fill_(1.0)
                bn.bias.copy_(b)
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0 - bn.eps)
                folded[c] = b
            else:
                c.bias.copy_(b)
        for name, param in model.named_parameters():
            if name in init and param.ndim == 1 and init[name].shape == tuple(param.shape):
                param.copy_(torch.from_numpy(init[name]))

    # Calibration: each folded convolution's output statistics, the network exact (eval mode).
    files = sorted(Path(a.images).glob("*.png")) + sorted(Path(a.images).glob("*.jpg"))
    files = files[:: max(1, len(files) // a.n)][: a.n]
    x = torch.stack([letterbox(f, a.img) for f in files])
    stats = {}
    hooks = [c.register_forward_hook(lambda c, i, o: stats.__setitem__(c, (o.mean((0, 2, 3)), o.std((0, 2, 3)))))
             for c in folded]
    with torch.no_grad():
        model(x)
    for h in hooks:
        h.remove()
    with torch.no_grad():
        for c, b in folded.items():
            bn = bn_of[c]
            mean, std = stats[c]
            std = std.clamp(min=(2 * bn.eps) ** 0.5)
            bn.running_mean.copy_(mean)
            bn.running_var.copy_(std**2 - bn.eps)
            bn.weight.copy_(std)
            bn.bias.copy_(b + mean)

    import onnxruntime as ort

    s = ort.InferenceSession(a.onnx, providers=["CPUExecutionProvider"])
    _, _, h, w = s.get_inputs()[0].shape
    xr = np.random.default_rng(0).random((1, 3, h, w), dtype=np.float32)
    want = s.run(None, {s.get_inputs()[0].name: xr})[0]
    with torch.no_grad():
        got = model(torch.from_numpy(xr))[0].numpy()
    diff = float(np.abs(got - want).max())
    if got.shape != want.shape or diff > 1e-3:
        raise SystemExit(f"rebuilt model differs from {a.onnx}: {got.shape} against {want.shape}, max {diff}")
    print(f"{a.out}: {len(order)} convolutions, {len(folded)} BatchNorms calibrated on {len(files)} images; "
          f"output equals onnxruntime's to {diff:.1e}")
    torch.save({"model": model, "epoch": -1, "optimizer": None, "ema": None, "updates": 0}, a.out)


if __name__ == "__main__":
    main()
