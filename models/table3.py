#!/usr/bin/env python3
"""Print the paper's Table 3 (ablation: params, GFLOPs at 640, fused layers) for the five
variants defined in models/, next to the paper's values, and check each within 1 %.

    python models/table3.py            # needs torch, thop and the yolov5 package (see models/README.md)

Counting as the paper's numbers were made (YOLOv5 v6.x ``model.fuse()`` summary, nc = 2):
params = all parameters of the fused model (the paper truncates to two decimals); GFLOPs =
thop MACs x 2 at 640 x 640; layers = every module instance of the fused model. In v6.x each
Conv built its own SiLU, newer yolov5 releases share one, so the count walks the module tree
without removing duplicates. Edge sizes of the same design are printed after the table.
Exit status 1 if a row is off by more than 1 %.
"""

import copy
import logging
import sys
import warnings
from pathlib import Path

warnings.filterwarnings("ignore")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import thop  # noqa: E402
import torch  # noqa: E402
import yaml  # noqa: E402

import teabud_modules  # noqa: E402

teabud_modules.register()
from yolov5.models.yolo import Model  # noqa: E402
from yolov5.utils.general import LOGGER  # noqa: E402

LOGGER.setLevel(logging.ERROR)

# Table 3 of the paper: params (M), GFLOPs, layers.
TABLE3 = [
    ("YOLOv5l", "arch/yolov5l.yaml", 46.11, 107.7, 367),
    ("YOLOv5l + CAM", "arch/yolov5l-cam.yaml", 46.13, 107.7, 377),
    ("YOLOv5l + BiFPN", "arch/yolov5l-bifpn.yaml", 46.37, 108.5, 367),
    ("YOLOv5l + CAM + BiFPN", "arch/yolov5l-cam-bifpn.yaml", 46.4, 108.6, 377),
    ("YOLOv5l + CAM + BiFPN + GhostConv", "yolov5l-cam-bifpn-ghost.yaml", 29.25, 59.8, 624),
]
EDGE = [
    ("YOLOv5n (plain)", "arch/yolov5n.yaml"),
    ("YOLOv5n + CAM + BiFPN + GhostConv", "yolov5n-cam-bifpn-ghost.yaml"),
    ("YOLOv5s + CAM + BiFPN + GhostConv", "yolov5s-cam-bifpn-ghost.yaml"),
]


def measure(cfg, nc=2, size=640):
    d = yaml.safe_load((HERE / cfg).read_text())
    d["nc"] = nc
    model = Model(d).eval().fuse()
    params = sum(p.numel() for p in model.parameters())
    stride = 64
    macs = thop.profile(copy.deepcopy(model), inputs=(torch.empty(1, 3, stride, stride),), verbose=False)[0]
    gflops = macs * 2 / 1e9 * (size / stride) ** 2
    layers = len(list(model.named_modules(remove_duplicate=False)))
    return params, gflops, layers


def main():
    ok = True
    print(f"{'model':36s} {'params M':>9s} {'paper':>7s} {'GFLOPs':>7s} {'paper':>6s} {'layers':>6s} {'paper':>5s}  max dev")
    for name, cfg, p_paper, g_paper, l_paper in TABLE3:
        p, g, layers = measure(cfg)
        pm = int(p / 1e4) / 100  # truncated, as the paper's
        dev = max(abs(pm - p_paper) / p_paper, abs(round(g, 1) - g_paper) / g_paper, abs(layers - l_paper) / l_paper)
        ok &= dev <= 0.01
        print(f"{name:36s} {pm:9.2f} {p_paper:7.2f} {g:7.1f} {g_paper:6.1f} {layers:6d} {l_paper:5d}  {100 * dev:5.2f} %")
    print("\nEdge sizes of the same design (nc = 1, as trained here; GFLOPs at 640 and 320)")
    for name, cfg in EDGE:
        p, g, layers = measure(cfg, nc=1)
        print(f"{name:36s} {p / 1e6:9.3f} M {g:7.2f} G {g / 4:7.2f} G  {layers:4d} layers")
    print("\nall rows within 1 % of the paper" if ok else "\nSOME ROWS ARE OFF BY MORE THAN 1 %")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
