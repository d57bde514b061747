#!/usr/bin/env python3
"""Reference data from librealsense itself (pyrealsense2 from PyPI), for teabud's tests.

Writes into tests/fixtures/realsense/:
  projection.json  pixel -> point (rs2_deproject_pixel_to_point) and point -> pixel
                   (rs2_project_point_to_pixel) for each distortion model, with the intrinsics
  d435_camera.json intrinsics of both streams, depth scale and depth->colour extrinsics of the
                   real D435 recording tests/fixtures/realsense/single_depth_color_640x480.bag
  d435_depth.png   its raw (unaligned) depth frame, 16-bit PNG, depth units
  d435_aligned.png the same frame aligned to colour by librealsense's rs.align block

Run by hand (needs pyrealsense2, numpy, pillow): python3 tools/make_realsense_fixtures.py
"""
import json
import pathlib

import numpy as np
import pyrealsense2 as rs
from PIL import Image

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUT = ROOT / "tests" / "fixtures" / "realsense"
BAG = OUT / "single_depth_color_640x480.bag"

MODELS = {
    # name: (distortion, coeffs) with magnitudes like real D4xx / T265 / fisheye calibrations
    "none": (rs.distortion.none, [0, 0, 0, 0, 0]),
    "brown_conrady": (rs.distortion.brown_conrady, [0.12, -0.25, 0.0012, -0.0008, 0.09]),
    "inverse_brown_conrady": (rs.distortion.inverse_brown_conrady, [-0.055, 0.065, 0.0007, 0.0011, -0.021]),
    "kannala_brandt4": (rs.distortion.kannala_brandt4, [-0.0047, 0.0389, -0.0367, 0.0059, 0]),
}


def intrinsics_json(i):
    return {
        "width": i.width, "height": i.height, "fx": i.fx, "fy": i.fy, "ppx": i.ppx, "ppy": i.ppy,
        "model": str(i.model).split(".")[-1], "coeffs": list(i.coeffs),
    }


def projection():
    cases = []
    for name, (model, coeffs) in MODELS.items():
        i = rs.intrinsics()
        i.width, i.height = 848, 480
        i.fx, i.fy, i.ppx, i.ppy = 421.5, 421.9, 425.3, 236.8
        i.model, i.coeffs = model, coeffs
        samples = []
        for v in np.linspace(0, i.height - 1, 7):
            for u in np.linspace(0, i.width - 1, 9):
                for depth in (0.2, 0.55):
                    p = rs.rs2_deproject_pixel_to_point(i, [float(u), float(v)], depth)
                    back = rs.rs2_project_point_to_pixel(i, p)
                    samples.append({"pixel": [float(u), float(v)], "depth": depth, "point": p, "reprojected": back})
        cases.append({"name": name, "intrinsics": intrinsics_json(i), "samples": samples})
    (OUT / "projection.json").write_text(json.dumps({"source": f"pyrealsense2 {rs.__version__}", "cases": cases}, indent=1))


def alignment():
    cfg = rs.config()
    cfg.enable_device_from_file(str(BAG), repeat_playback=False)
    pipe = rs.pipeline()
    prof = pipe.start(cfg)
    prof.get_device().as_playback().set_real_time(False)
    frames = pipe.wait_for_frames(5000)
    depth = frames.get_depth_frame()
    aligned = rs.align(rs.stream.color).process(frames).get_depth_frame()
    dp = depth.profile.as_video_stream_profile()
    cp = frames.get_color_frame().profile.as_video_stream_profile()
    ext = dp.get_extrinsics_to(cp)
    camera = {
        "source": f"{BAG.name}, read and aligned by pyrealsense2 {rs.__version__}",
        "depth_scale": prof.get_device().first_depth_sensor().get_depth_scale(),
        "depth": intrinsics_json(dp.get_intrinsics()),
        "color": intrinsics_json(cp.get_intrinsics()),
        # librealsense's rs2_extrinsics: rotation column-major, translation in metres
        "depth_to_color": {"rotation": list(ext.rotation), "translation": list(ext.translation)},
        "aligned_intrinsics": intrinsics_json(aligned.profile.as_video_stream_profile().get_intrinsics()),
    }
    pipe.stop()
    (OUT / "d435_camera.json").write_text(json.dumps(camera, indent=1))
    for name, frame in (("d435_depth.png", depth), ("d435_aligned.png", aligned)):
        arr = np.asanyarray(frame.get_data()).astype(np.uint16)
        Image.fromarray(arr).save(OUT / name, optimize=True)


if __name__ == "__main__":
    OUT.mkdir(parents=True, exist_ok=True)
    projection()
    alignment()
    print("written to", OUT)
