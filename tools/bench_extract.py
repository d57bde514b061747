#!/usr/bin/env python3
"""The whole extraction chain on a ~10 k-point box: teabud against Open3D doing the same
steps, one thread each, side by side in one run; prints both times and the ratio.

The box is a synthetic detection (`teabud synth detections`, seed 3, shoot at 0.20-0.24 m),
the frame whose box holds the number of valid depth pixels nearest to 10 000. Both sides get
the same depth PNG, camera and box, and the same parameters (teabud's defaults, with the box
margin off so the box given is the box used; radius and eps as teabud scaled them):

  step          teabud                           Open3D
  deprojection  + passthrough (nearest dense     create_from_depth_image, numpy for the
                depth)                           nearest dense depth, crop to the z range
  radius        RadiusFilter                     remove_radius_outlier
  dbscan        Dbscan                           cluster_dbscan
  choice        size x centrality                numpy on the labels
  voxel         nearest-to-centre, 800 cap       voxel_down_sample (mean), 800 cap

The equality of the kept points and clusters is checked on the way (the same counts).

usage: OMP_NUM_THREADS=1 python3 tools/bench_extract.py [path/to/teabud] [--repeat N]
"""
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from crosscheck_open3d import read_png16, teabud_binary  # noqa: E402

# The chain's settings on both sides (teabud's defaults but for the passthrough's range,
# which bench.toml sets from here).
P = dict(front=0.01, behind=0.05, window=0.005, fraction=0.03, min_pixels=10, nb=3, min_points=6,
         cell=(0.002, 0.002, 0.001), cap=800)


def median_time(fn, repeat):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append((time.perf_counter() - t) * 1e6)
    return float(np.median(times)), out


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    repeat = int(sys.argv[sys.argv.index("--repeat") + 1]) if "--repeat" in sys.argv else 50
    if args and args[0].isdigit():
        args = args[1:]
    exe = args[0] if args else teabud_binary()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        subprocess.run([exe, "synth", "detections", tmp, "--n", "40", "--seed", "3", "--distance", "0.2,0.24"],
                       check=True, stderr=subprocess.DEVNULL)
        det = json.loads((tmp / "detections.json").read_text())
        cam = json.loads((tmp / "camera.json").read_text())
        frame = min(det["frames"], key=lambda f: abs(f["valid_in_box"] - 10000))
        box = frame["box"]
        # The passthrough's range is given on both sides, so the comparison does not follow
        # teabud's defaults.
        (tmp / "bench.toml").write_text(
            "[extract]\nbox_margin = 0.0\nbackground_tolerance_m = 0.0\n"
            # Steps the Open3D side does not have: the occluder skip and the stem join.
            "occluder_gap_m = 0.0\nstem_join = false\n"
            f"front_m = {P['front']}\nbehind_m = {P['behind']}\n")
        rust = json.loads(subprocess.run(
            [exe, "cloud", "extract", tmp / frame["depth"], "--camera", tmp / "camera.json", "--box",
             ",".join(map(str, box)), "--config", tmp / "bench.toml", "--repeat", str(repeat * 4), "--json"],
            check=True, capture_output=True, text=True).stdout)
        depth = read_png16(tmp / frame["depth"])

    stats = rust["stats"]
    u0, v0, u1, v1 = stats["pixels_box"]
    c = cam["color"]
    scale = cam["depth_scale"]
    radius, eps = stats["radius_m"], stats["eps_m"]
    crop = np.ascontiguousarray(depth[v0:v1, u0:u1])
    intr = o3d.camera.PinholeCameraIntrinsic(u1 - u0, v1 - v0, c["fx"], c["fy"], c["ppx"] - u0, c["ppy"] - v0)

    def passthrough():
        pcd = o3d.geometry.PointCloud.create_from_depth_image(
            o3d.geometry.Image(crop), intr, depth_scale=1.0 / scale, depth_trunc=1.5)
        z = np.sort(crop[crop > 0]).astype(np.int64)
        need = max(int(np.ceil(P["fraction"] * len(z))), P["min_pixels"])
        win = round(P["window"] / scale)
        ok = np.nonzero(z[need - 1:] - z[:len(z) - need + 1] <= win)[0]
        near = z[ok[0]] * scale if len(ok) else z[0] * scale
        bb = o3d.geometry.AxisAlignedBoundingBox([-10, -10, near - P["front"] - 1e-4], [10, 10, near + P["behind"] + 1e-4])
        return pcd.crop(bb)

    t_pass, pcd = median_time(passthrough, repeat)
    t_rad, (filtered, _) = median_time(lambda: pcd.remove_radius_outlier(nb_points=P["nb"], radius=radius), repeat)
    t_db, labels = median_time(lambda: np.asarray(filtered.cluster_dbscan(eps=eps, min_points=P["min_points"])), repeat)

    def choose():
        pts = np.asarray(filtered.points)
        best, best_score = -1, None
        cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        hx, hy = max((box[2] - box[0]) / 2, 1), max((box[3] - box[1]) / 2, 1)
        for lab in range(labels.max() + 1):
            q = pts[labels == lab]
            m = q.mean(0)
            du = (c["fx"] * m[0] / m[2] + c["ppx"] - cx) / hx
            dv = (c["fy"] * m[1] / m[2] + c["ppy"] - cy) / hy
            s = len(q) * max(0.05, 1 - du * du - dv * dv)
            if best_score is None or s > best_score:
                best, best_score = lab, s
        return filtered.select_by_index(np.nonzero(labels == best)[0])

    t_choose, cluster = median_time(choose, repeat)

    def voxel():
        size = np.array(P["cell"])
        while True:
            down = cluster.voxel_down_sample(voxel_size=float(size[0]))
            if len(down.points) <= P["cap"]:
                return down
            size = size * 1.25

    t_vox, down = median_time(voxel, repeat)
    o3d_total = t_pass + t_rad + t_db + t_choose + t_vox

    same = (len(pcd.points) == stats["in_range"], len(filtered.points) == stats["after_radius"],
            labels.max() + 1 == stats["clusters"], len(cluster.points) == stats["cluster_points"])
    ours = rust["median_us"]
    print(f"box {box} ({frame['valid_in_box']} valid depth pixels, shoot at {frame['distance_m']:.3f} m); "
          f"teabud median of {rust['repeat']}, Open3D {o3d.__version__} median of {repeat}, one thread each")
    print(f"points: in range {stats['in_range']}, after radius {stats['after_radius']}, clusters {stats['clusters']}, "
          f"bud cluster {stats['cluster_points']}; Open3D the same: {all(same)} {same}")
    print(f"{'step':14} {'teabud us':>10} {'Open3D us':>10} {'ratio':>7}")
    rows = [("deproject+pass", ours["passthrough_us"], t_pass), ("radius", ours["radius_us"], t_rad),
            ("dbscan", ours["dbscan_us"], t_db), ("choice", ours["choose_us"], t_choose), ("voxel", ours["voxel_us"], t_vox),
            ("chain", rust["median_total_us"], o3d_total)]
    for name, a, b in rows:
        print(f"{name:14} {a:10.0f} {b:10.0f} {b / max(a, 1e-9):6.1f}x")
    return 0 if all(same) else 1


if __name__ == "__main__":
    sys.exit(main())
