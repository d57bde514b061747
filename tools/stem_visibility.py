#!/usr/bin/env python3
"""How many of a synthetic recording's labelled buds show their stem to the camera at all.

For each labelled bud (visible >= 0.3, as `teabud eval-replay` counts them), twelve points
along its true stem (v1 -> v0, 5-90 % of the way up) are projected into the depth image. A
point is seen when it falls inside the bud's box and the depth there is within 4 mm of the
point's own depth (the stem is 0.8-1.5 mm in radius; anything nearer hides it). A bud whose
stem shows at fewer than 2 of the 12 points has a stem the camera cannot see: no cut can
give its Z (the stem's direction) any point to rest on.

    python3 tools/stem_visibility.py samples/field [RECORDING ...]

With `--wrong EVAL.json` (one recording: `teabud eval-replay REC --breakdown --json >
EVAL.json`), it also lists the replay's wrong poses one by one: the class of miss, the
errors, and at how many of the 12 points the true stem shows, is hidden by something nearer
the camera, or has no depth or only the background behind it (over the whole image: a
hidden stem often lies below the box, which covers what is seen). A wrong pose is matched to
its true bud by the box (the highest IoU in its frame).

Needs numpy and Pillow. Pinhole colour intrinsics only (the renderer's; depth aligned).
"""
import json
import sys

import numpy as np
from PIL import Image


def stem_points(bud, depth, c, in_box=True, samples=12, tol_m=0.004):
    """(seen, nearer, missing) of the stem's sample points (inside the bud's box, or in the
    whole image): seen within tol_m of the point's depth, something nearer the camera, no
    depth or a depth behind."""
    v = np.array(bud["vertices"])
    x1, y1, x2, y2 = bud["box"]
    h, w = depth.shape
    seen = nearer = missing = 0
    for s in np.linspace(0.05, 0.9, samples):
        p = v[1] + (v[0] - v[1]) * s
        u = c["fx"] * p[0] / p[2] + c["ppx"]
        r = c["fy"] * p[1] / p[2] + c["ppy"]
        ui, ri = int(round(u)), int(round(r))
        if not (0 <= ui < w and 0 <= ri < h) or (in_box and not (x1 <= u <= x2 and y1 <= r <= y2)):
            continue
        d = depth[ri, ui]
        if d > 0 and abs(d - p[2]) <= tol_m:
            seen += 1
        elif d > 0 and d < p[2]:
            nearer += 1
        else:
            missing += 1
    return seen, nearer, missing


def frames(rec):
    """The recording's labelled frames, one at a time: (seq, gt frame, depth in metres,
    intrinsics). The depth file is the one frames.jsonl names for the frame's seq (gt.json's
    frames are in the recording's order; without a seq, a frame's place is its seq)."""
    gt = json.load(open(f"{rec}/gt.json"))
    cam = json.load(open(f"{rec}/camera.json"))
    c, scale = cam["color"], cam.get("depth_scale", 0.001)
    with open(f"{rec}/frames.jsonl") as f:
        files = [json.loads(line) for line in f if line.strip()]
    depth_of = {r.get("seq", i): r["depth"] for i, r in enumerate(files)}
    for i, frame in enumerate(gt["frames"]):
        seq = frame.get("seq", i)
        depth = np.array(Image.open(f"{rec}/{depth_of[seq]}")).astype(np.float32) * np.float32(scale)
        yield seq, frame, depth, c


def stems_seen(loaded, min_visible=0.3):
    total = hidden = 0
    for _, frame, depth, c in loaded:
        for bud in frame["buds"]:
            if bud["visible"] < min_visible:
                continue
            total += 1
            hidden += stem_points(bud, depth, c)[0] < 2
    return total, hidden


def iou(a, b):
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    inter = max(w, 0) * max(h, 0)
    area = lambda r: (r[2] - r[0]) * (r[3] - r[1])
    return inter / max(area(a) + area(b) - inter, 1e-9)


def wrong_poses(loaded, eval_json):
    score = json.load(open(eval_json))["score"]
    wrong = score.get("wrong_poses")
    if wrong is None:
        sys.exit(f"{eval_json}: no wrong_poses (run teabud eval-replay with --breakdown --json)")
    # The replay names frames by their `seq` (gt.json's), not by their place in the file.
    by_seq = {seq: (frame, depth, c) for seq, frame, depth, c in loaded}
    print(f"{len(wrong)} wrong poses of {score['matched']} matched: seq, box, miss, Z / origin error; "
          "the true stem's 12 points: seen / hidden by something nearer / no depth or background")
    covered = 0
    for w in wrong:
        frame, depth, c = by_seq[w["seq"]]
        bud = max(frame["buds"], key=lambda b: iou(b["box"], w["box"]))
        seen, nearer, missing = stem_points(bud, depth, c, in_box=False)
        covered += seen < 2
        box = ", ".join(f"{x:.0f}" for x in w["box"])
        z = "-" if w["z_deg"] is None else f"{w['z_deg']:.1f} deg"
        o = "-" if w["origin_mm"] is None else f"{w['origin_mm']:.1f} mm"
        print(f"  {w['seq']:4d}  {'[' + box + ']':<22}  {w['miss']:<11}  {z:>9} / {o:>8}  "
              f"stem {seen:2d} / {nearer:2d} / {missing:2d}{'  (not in view)' if seen < 2 else ''}")
    print(f"{covered} of {len(wrong)} wrong poses have a stem the camera cannot see (fewer than 2 of 12 points)")


def main():
    args = sys.argv[1:]
    wrong = None
    if "--wrong" in args:
        k = args.index("--wrong")
        wrong = args[k + 1] if k + 1 < len(args) else sys.exit(__doc__)
        del args[k : k + 2]
    if not args or (wrong and len(args) != 1):
        sys.exit(__doc__)
    all_total = all_hidden = 0
    for rec in args:
        # Streamed, unless --wrong needs the frames a second time (one recording only).
        loaded = list(frames(rec)) if wrong else frames(rec)
        total, hidden = stems_seen(loaded)
        all_total += total
        all_hidden += hidden
        print(f"{rec}: {total} labelled buds, {hidden} with the stem hidden ({100 * hidden / max(total, 1):.1f} %)")
    if len(args) > 1:
        print(f"all: {all_total} labelled buds, {all_hidden} with the stem hidden ({100 * all_hidden / max(all_total, 1):.1f} %)")
    if wrong:
        wrong_poses(loaded, wrong)


if __name__ == "__main__":
    main()
