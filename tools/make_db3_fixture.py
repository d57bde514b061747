#!/usr/bin/env python3
"""A small ROS 2 (.db3) recording written by the real librealsense (pyrealsense2 >= 2.59),
for teabud's reader tests.

A software device with a depth sensor (Z16, 64 x 48, depth unit 1 mm) and a colour sensor
(RGB8, 64 x 48, Brown-Conrady intrinsics with non-zero coefficients), depth-to-colour
extrinsics registered, three frames each with known patterns, recorded by rs.recorder.
Writes tests/fixtures/realsense/sw_device.db3 and sw_device_reference.json (the intrinsics,
extrinsics, timestamps and pixels it pushed, as lists).

usage: pip install pyrealsense2 numpy && python3 tools/make_db3_fixture.py
"""
import json
import os
import pathlib
import time

import numpy as np
import pyrealsense2 as rs

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUT = ROOT / "tests" / "fixtures" / "realsense"
W, H, FRAMES = 64, 48, 3


def intrinsics(fx, ppx, ppy, model, coeffs):
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = W, H, fx, fx * 1.001, ppx, ppy
    i.model, i.coeffs = model, coeffs
    return i


def stream(kind, uid, fmt, bpp, intr):
    v = rs.video_stream()
    v.type, v.index, v.uid, v.width, v.height, v.fps, v.bpp, v.fmt = kind, 0, uid, W, H, 30, bpp, fmt
    v.intrinsics = intr
    return v


def main():
    path = OUT / "sw_device.db3"
    if path.exists():
        path.unlink()
    dev = rs.software_device()
    depth_sensor, color_sensor = dev.add_sensor("Depth"), dev.add_sensor("Color")
    d_intr = intrinsics(50.25, 31.75, 23.5, rs.distortion.brown_conrady, [0, 0, 0, 0, 0])
    c_intr = intrinsics(60.5, 32.25, 24.125, rs.distortion.inverse_brown_conrady, [0.01, -0.02, 0.001, 0.002, 0.003])
    dp = depth_sensor.add_video_stream(stream(rs.stream.depth, 0, rs.format.z16, 2, d_intr))
    cp = color_sensor.add_video_stream(stream(rs.stream.color, 1, rs.format.rgb8, 3, c_intr))
    depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)
    ext = rs.extrinsics()
    ext.rotation = [0.9998633, 0.010308668, -0.012926969, -0.010310043, 0.99994683, -3.9757888e-5,
                    0.012925872, 0.00017303006, 0.99991643]
    ext.translation = [0.0143113, 0.000602306, 0.000610804]
    dp.register_extrinsics_to(cp, ext)
    rec = rs.recorder(str(path), dev)
    depth_sensor.open(dp)
    color_sensor.open(cp)
    q = rs.frame_queue(16)
    depth_sensor.start(q)
    color_sensor.start(q)
    pushed = {"depth": [], "color": []}
    for k in range(FRAMES):
        ts = 1000.0 + 33.3 * k
        depth = (np.arange(W * H, dtype=np.uint16).reshape(H, W) * (k + 1) + 300) % 4000
        depth[5:9, 7:11] = 0
        color = np.zeros((H, W, 3), np.uint8)
        color[..., 0] = (np.arange(W) * 4 + k) % 256
        color[..., 1] = (np.arange(H)[:, None] * 5) % 256
        color[..., 2] = 17 * (k + 1)
        for sensor, prof, img, bpp, key in ((depth_sensor, dp, depth, 2, "depth"), (color_sensor, cp, color, 3, "color")):
            f = rs.software_video_frame()
            f.pixels = img.tobytes()
            f.stride, f.bpp = W * bpp, bpp
            f.timestamp, f.domain, f.frame_number = ts, rs.timestamp_domain.hardware_clock, k
            f.profile = prof.as_video_stream_profile()
            if key == "depth":
                f.depth_units = 0.001
            sensor.on_video_frame(f)
            pushed[key].append({"timestamp_ms": ts, "pixels": img.flatten().tolist()})
        time.sleep(0.05)
    time.sleep(0.2)
    depth_sensor.stop(); color_sensor.stop()
    depth_sensor.close(); color_sensor.close()
    del rec
    time.sleep(0.2)
    ref = {"source": f"pyrealsense2 {rs.__version__} software device + rs.recorder",
           "depth": {"width": W, "height": H, "fx": d_intr.fx, "fy": d_intr.fy, "ppx": d_intr.ppx, "ppy": d_intr.ppy,
                     "model": "brown_conrady", "coeffs": list(d_intr.coeffs)},
           "color": {"width": W, "height": H, "fx": c_intr.fx, "fy": c_intr.fy, "ppx": c_intr.ppx, "ppy": c_intr.ppy,
                     "model": "inverse_brown_conrady", "coeffs": list(c_intr.coeffs)},
           "depth_scale": 0.001, "depth_to_color": {"rotation": list(ext.rotation), "translation": list(ext.translation)},
           "frames": pushed}
    (OUT / "sw_device_reference.json").write_text(json.dumps(ref))
    print("written", path, os.path.getsize(path), "bytes")


if __name__ == "__main__":
    main()
