#!/usr/bin/env python3
"""teabud's cloud filters against Open3D (and the voxel filter against a NumPy reference).

On clouds with outliers and background -- synthetic bud-like scenes and crops of the real
D435 frame in tests/fixtures/realsense -- runs `teabud cloud radius|dbscan|voxel` and
compares:
  radius  the kept points with Open3D's remove_radius_outlier(nb_points, radius): equal,
          point for point, in order;
  dbscan  the labels with Open3D's cluster_dbscan(eps, min_points): the same partition
          (and it reports whether the label numbers are equal too);
  voxel   the kept points with a NumPy nearest-to-cell-centre reference on the same grid.
Exit status 1 on any difference. CI runs it (open3d-cpu and numpy in a venv).

usage: python3 tools/crosscheck_open3d.py [path/to/teabud]
"""
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import numpy as np
import open3d as o3d
import zlib

ROOT = pathlib.Path(__file__).resolve().parent.parent


def teabud_binary():
    if len(sys.argv) > 1:
        return sys.argv[1]
    target = os.environ.get("CARGO_TARGET_DIR", str(ROOT / "target"))
    return str(pathlib.Path(target) / "release" / "teabud")


def write_ply(path, pts):
    pts = np.ascontiguousarray(pts, dtype="<f4")
    header = (
        "ply\nformat binary_little_endian 1.0\nelement vertex %d\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n" % len(pts)
    )
    with open(path, "wb") as f:
        f.write(header.encode())
        f.write(pts.tobytes())


def read_ply(path):
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    assert "binary_little_endian" in header and "property float z" in header, header
    n = int(header.split("element vertex ")[1].split()[0])
    return np.frombuffer(data[end:end + 12 * n], dtype="<f4").reshape(n, 3)


def synthetic_scene(seed):
    """A bud-like curved surface, a leafy background 3-8 cm behind it, flying pixels and
    uniform outliers, as a depth camera at ~0.3 m would give: about 10 k points."""
    rng = np.random.default_rng(seed)
    z0 = rng.uniform(0.22, 0.45)
    # Bud: a half ellipsoid shell facing the camera, 10 x 25 x 8 mm semi-axes.
    n_bud = 4000
    th = rng.uniform(0, np.pi, n_bud)
    ph = rng.uniform(-np.pi / 2, np.pi / 2, n_bud)
    bud = np.stack([0.010 * np.cos(ph) * np.cos(th), 0.025 * np.sin(ph), -0.008 * np.cos(ph) * np.sin(th) + z0], 1)
    # Stem: a thin cylinder below.
    n_stem = 800
    t = rng.uniform(0, 0.02, n_stem)
    a = rng.uniform(-np.pi / 2, np.pi / 2, n_stem)
    stem = np.stack([0.0015 * np.sin(a), 0.025 + t, z0 - 0.0015 * np.cos(a)], 1)
    # Background: a bumpy tilted surface behind.
    n_bg = 4500
    xy = rng.uniform(-0.04, 0.04, (n_bg, 2))
    gap = rng.uniform(0.03, 0.08)
    zb = z0 + gap + 0.2 * xy[:, 0] + 0.005 * np.sin(xy[:, 1] * 300)
    bg = np.column_stack([xy, zb])
    # Flying pixels between bud and background, uniform outliers in the whole box.
    n_fly = 300
    src = bud[rng.integers(0, n_bud, n_fly)]
    fly = src + np.column_stack([np.zeros((n_fly, 2)), rng.uniform(0.003, gap, n_fly)])
    n_out = 400
    out = np.column_stack([rng.uniform(-0.04, 0.04, (n_out, 2)), rng.uniform(z0 - 0.02, z0 + gap + 0.01, n_out)])
    pts = np.vstack([bud, stem, bg, fly, out])
    pts += rng.normal(0, 0.0007, pts.shape)
    # Depth quantised to 1 mm like a D4xx; shuffled so input order is arbitrary.
    pts[:, 2] = np.round(pts[:, 2] * 1000) / 1000
    return pts[rng.permutation(len(pts))].astype(np.float32)


def real_crops():
    """Crops of the real D435 frame (aligned to colour), deprojected with its intrinsics."""
    cam = json.loads((ROOT / "tests/fixtures/realsense/d435_camera.json").read_text())
    c = cam["color"]
    depth = read_png16(ROOT / "tests/fixtures/realsense/d435_aligned.png")
    crops = []
    for (u0, v0, u1, v1) in [(250, 150, 360, 260), (40, 300, 150, 420)]:
        v, u = np.mgrid[v0:v1, u0:u1]
        z = depth[v0:v1, u0:u1].astype(np.float32) * np.float32(cam["depth_scale"])
        ok = z > 0
        x = (u[ok].astype(np.float32) - np.float32(c["ppx"])) / np.float32(c["fx"]) * z[ok]
        y = (v[ok].astype(np.float32) - np.float32(c["ppy"])) / np.float32(c["fy"]) * z[ok]
        crops.append(np.column_stack([x, y, z[ok]]).astype(np.float32))
    return crops


def read_png16(path):
    """A 16-bit greyscale PNG (no pillow needed): zlib inflate and PNG filters undone."""
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, w = 8, b"", None
    while pos < len(data):
        ln = int.from_bytes(data[pos:pos + 4], "big")
        typ = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + ln]
        if typ == b"IHDR":
            w, h, bd, ct = int.from_bytes(body[0:4], "big"), int.from_bytes(body[4:8], "big"), body[8], body[9]
            assert bd == 16 and ct == 0 and body[12] == 0, "16-bit grey, not interlaced"
        elif typ == b"IDAT":
            idat += body
        pos += 12 + ln
    raw = zlib.decompress(idat)
    bpp, stride = 2, w * 2
    out = np.zeros((h, stride), np.uint8)
    prev = np.zeros(stride, np.int32)
    for r in range(h):
        f = raw[r * (stride + 1)]
        line = np.frombuffer(raw, np.uint8, stride, r * (stride + 1) + 1).astype(np.int32)
        cur = np.zeros(stride, np.int32)
        for i in range(stride):
            a = cur[i - bpp] if i >= bpp else 0
            b = prev[i]
            cc = prev[i - bpp] if i >= bpp else 0
            if f == 0:
                p = 0
            elif f == 1:
                p = a
            elif f == 2:
                p = b
            elif f == 3:
                p = (a + b) // 2
            else:
                pa, pb, pc = abs(b - cc), abs(a - cc), abs(a + b - 2 * cc)
                p = a if pa <= pb and pa <= pc else (b if pb <= pc else cc)
            cur[i] = (line[i] + p) & 0xFF
        out[r] = cur
        prev = cur
    return out.view(">u2").astype(np.uint16).reshape(h, w)


def voxel_reference(pts, size):
    """Nearest to the cell centre, the grid anchored half a cell below the minimum corner,
    in float32 as teabud computes it; ties broken by the coordinates; ordered by cell."""
    p = pts.astype(np.float32)
    cell = np.array(size, np.float32)
    mn = p.min(0) - np.float32(0.5) * cell
    rel = (p - mn) / cell
    ci = np.maximum(np.floor(rel), np.float32(0))
    centre = (ci + np.float32(0.5)) * cell
    off = (p - mn) - centre
    d2 = (off[:, 0] * off[:, 0] + off[:, 1] * off[:, 1]) + off[:, 2] * off[:, 2]
    k = ci.astype(np.int64)
    order = np.lexsort((p[:, 2], p[:, 1], p[:, 0], d2, k[:, 2], k[:, 1], k[:, 0]))
    ks = k[order]
    first = np.ones(len(order), bool)
    first[1:] = np.any(ks[1:] != ks[:-1], axis=1)
    return p[order[first]]


def same_partition(a, b):
    """Labels a and b describe the same clusters (noise -1 in both), up to renumbering."""
    if len(a) != len(b) or not np.array_equal(a == -1, b == -1):
        return False
    m = a != -1
    pairs = set(zip(a[m].tolist(), b[m].tolist()))
    return len(pairs) == len(set(a[m].tolist())) == len(set(b[m].tolist()))


def main():
    exe = teabud_binary()
    # Parameters at the scale of each cloud: bud scenes at 0.2-0.45 m (pixel spacing ~0.5 mm),
    # the real office frame at ~1.7 m (~2.8 mm).
    near = ([(0.002, 4), (0.003, 10), (0.005, 25)], [(0.002, 5), (0.003, 10), (0.005, 30)])
    far = ([(0.006, 4), (0.01, 10), (0.02, 40)], [(0.005, 5), (0.008, 10), (0.015, 30)])
    clouds = [("synthetic seed %d" % s, synthetic_scene(s), near) for s in range(4)]
    clouds += [("real D435 crop %d" % i, c, far) for i, c in enumerate(real_crops())]
    failures = 0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        for name, pts, (radius_params, dbscan_params) in clouds:
            src = tmp / "in.ply"
            write_ply(src, pts)
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
            for radius, nb in radius_params:
                out = tmp / "radius.ply"
                subprocess.run([exe, "cloud", "radius", src, out, "--radius", str(radius), "--min-points", str(nb)],
                               check=True, stdout=subprocess.DEVNULL)
                ours = read_ply(out)
                _, ind = pc.remove_radius_outlier(nb_points=nb, radius=radius)
                theirs = pts[np.asarray(ind, dtype=np.int64)]
                ok = ours.shape == theirs.shape and np.array_equal(ours, theirs)
                failures += not ok
                print(f"{'ok  ' if ok else 'FAIL'} radius  {name:20} r={radius} nb={nb}: kept {len(ours)} / Open3D {len(theirs)} of {len(pts)}")
            for eps, mp in dbscan_params:
                lab = tmp / "labels.txt"
                subprocess.run([exe, "cloud", "dbscan", src, "--eps", str(eps), "--min-points", str(mp), "--labels", lab],
                               check=True, stdout=subprocess.DEVNULL)
                ours = np.loadtxt(lab, dtype=np.int64)
                theirs = np.asarray(pc.cluster_dbscan(eps=eps, min_points=mp), dtype=np.int64)
                ok = same_partition(ours, theirs)
                failures += not ok
                identical = "labels identical" if np.array_equal(ours, theirs) else "labels renumbered"
                print(f"{'ok  ' if ok else 'FAIL'} dbscan  {name:20} eps={eps} min={mp}: {ours.max() + 1} clusters, "
                      f"{(ours == -1).sum()} noise / Open3D {theirs.max() + 1}, {(theirs == -1).sum()} ({identical})")
            for size in [(0.002, 0.002, 0.001), (0.005, 0.005, 0.005), (0.0013, 0.0021, 0.0017)]:
                out = tmp / "voxel.ply"
                subprocess.run([exe, "cloud", "voxel", src, out, "--size", ",".join(map(str, size))],
                               check=True, stdout=subprocess.DEVNULL)
                ours = read_ply(out)
                ref = voxel_reference(pts, size)
                ok = ours.shape == ref.shape and np.array_equal(ours, ref)
                failures += not ok
                print(f"{'ok  ' if ok else 'FAIL'} voxel   {name:20} cell={size}: {len(ours)} points / reference {len(ref)}")
    print(f"\n{failures} difference(s)")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
