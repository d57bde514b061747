#!/usr/bin/env python3
"""How many of a synthetic recording's labelled buds show their stem to the camera at all.

For each labelled bud (visible >= 0.3, as `teabud eval-replay` counts them), twelve points
along its true stem (v1 -> v0, 5-90 % of the way up) are projected into the depth image. A
point is seen when it falls inside the bud's box and the depth there is within 4 mm of the
point's own depth (the stem is 0.8-1.5 mm in radius; anything nearer hides it). A bud whose
stem shows at fewer than 2 of the 12 points has a stem the camera cannot see: no cut can
give its Z (the stem's direction) any point to rest on.

    python3 tools/stem_visibility.py samples/field [RECORDING ...]

Needs numpy and Pillow. Pinhole colour intrinsics only (the renderer's; depth aligned).
"""
import json
import sys

import numpy as np
from PIL import Image


def stems_seen(rec, min_visible=0.3, samples=12, tol_m=0.004):
    gt = json.load(open(f"{rec}/gt.json"))
    cam = json.load(open(f"{rec}/camera.json"))
    c, scale = cam["color"], cam.get("depth_scale", 0.001)
    total = hidden = 0
    for i, frame in enumerate(gt["frames"]):
        depth = np.array(Image.open(f"{rec}/{i:06d}.depth.png")).astype(float) * scale
        h, w = depth.shape
        for bud in frame["buds"]:
            if bud["visible"] < min_visible:
                continue
            total += 1
            v = np.array(bud["vertices"])
            x1, y1, x2, y2 = bud["box"]
            seen = 0
            for s in np.linspace(0.05, 0.9, samples):
                p = v[1] + (v[0] - v[1]) * s
                u = c["fx"] * p[0] / p[2] + c["ppx"]
                r = c["fy"] * p[1] / p[2] + c["ppy"]
                ui, ri = int(round(u)), int(round(r))
                if not (x1 <= u <= x2 and y1 <= r <= y2 and 0 <= ui < w and 0 <= ri < h):
                    continue
                d = depth[ri, ui]
                seen += d > 0 and abs(d - p[2]) <= tol_m
            hidden += seen < 2
    return total, hidden


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    all_total = all_hidden = 0
    for rec in sys.argv[1:]:
        total, hidden = stems_seen(rec)
        all_total += total
        all_hidden += hidden
        print(f"{rec}: {total} labelled buds, {hidden} with the stem hidden ({100 * hidden / max(total, 1):.1f} %)")
    if len(sys.argv) > 2:
        print(f"all: {all_total} labelled buds, {all_hidden} with the stem hidden ({100 * all_hidden / max(all_total, 1):.1f} %)")


if __name__ == "__main__":
    main()
