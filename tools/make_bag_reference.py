#!/usr/bin/env python3
"""An independent decode of the real D435 bag, for teabud's reader tests.

Reads tests/fixtures/realsense/single_depth_color_640x480.bag with the `rosbags` package
(pure Python, PyPI) and writes tests/fixtures/realsense/d435_bag_reference.json: both
streams' CameraInfo (size, K, D, model name), the depth unit, each stream's tf, and every
depth and colour image's header stamp, size, encoding and a checksum of its pixel bytes
(h = h * 31 + byte, mod 2^64, over the rows without padding).

usage: pip install rosbags && python3 tools/make_bag_reference.py
"""
import json
import pathlib

from rosbags.rosbag1 import Reader
from rosbags.typesys import Stores, get_typestore

ROOT = pathlib.Path(__file__).resolve().parent.parent
BAG = ROOT / "tests/fixtures/realsense/single_depth_color_640x480.bag"
MASK = (1 << 64) - 1


def checksum(data: bytes) -> str:
    h = 0
    for b in data:
        h = (h * 31 + b) & MASK
    return f"{h:016x}"


def main():
    ts = get_typestore(Stores.ROS1_NOETIC)
    out = {"source": "rosbags (pure-Python ROS bag reader, PyPI)", "images": [], "camera_info": {}, "tf": {}}
    with Reader(BAG) as r:
        for c, t, raw in r.messages():
            topic = c.topic
            if topic.endswith("/image/data"):
                m = ts.deserialize_ros1(raw, c.msgtype)
                stream = "depth" if "/Depth_" in topic else "color"
                bpp = {"mono16": 2, "16UC1": 2, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}[m.encoding]
                data = bytes(m.data)
                rows = b"".join(data[y * m.step:y * m.step + m.width * bpp] for y in range(m.height))
                out["images"].append({
                    "stream": stream, "stamp_ms": m.header.stamp.sec * 1e3 + m.header.stamp.nanosec * 1e-6,
                    "width": m.width, "height": m.height, "encoding": m.encoding, "checksum": checksum(rows),
                })
            elif topic.endswith("/info/camera_info"):
                m = ts.deserialize_ros1(raw, c.msgtype)
                stream = "depth" if "/Depth_" in topic else "color"
                out["camera_info"][stream] = {"width": m.width, "height": m.height, "model": m.distortion_model,
                                              "K": list(map(float, m.K)), "D": list(map(float, m.D))}
            elif topic.endswith("/option/Depth Units/value"):
                out["depth_units"] = float(ts.deserialize_ros1(raw, c.msgtype).data)
            elif "/tf/" in topic:
                m = ts.deserialize_ros1(raw, c.msgtype)
                stream = "depth" if "/Depth_" in topic else "color"
                tr, q = m.translation, m.rotation
                out["tf"][stream] = {"translation": [tr.x, tr.y, tr.z], "rotation_xyzw": [q.x, q.y, q.z, q.w]}
    path = ROOT / "tests/fixtures/realsense/d435_bag_reference.json"
    path.write_text(json.dumps(out, indent=1))
    print("written", path)


if __name__ == "__main__":
    main()
