#!/usr/bin/env python3
"""The ROS 2 output checked by a DDS implementation that is not ours.

A CycloneDDS subscriber (the `cyclonedds` Python package: Eclipse Cyclone DDS, the rmw of
several ROS 2 distributions) reads `geometry_msgs/PoseArray` and `vision_msgs/Detection3DArray`
as ROS 2 names them on the wire, while `teabud replay` publishes a recording with
`--output ros2:TOPIC` and `--output jsonl:FILE`. Every frame's three messages must arrive and
equal the JSON Lines records: the targets' origins, orientations (x, y, z, w), picking
points, ids, classes and confidences, `header.stamp` (the capture time) and
`header.frame_id`.

Nothing leaves this host: Cyclone is bound to `lo` with multicast off and 127.0.0.1 as its
one unicast peer, and teabud runs with `[ros2] interfaces = ["127.0.0.1"]` (no multicast
socket, only 127.0.0.1 announced). Run inside a network namespace of loopback only
(`unshare -n`) as CI does, nothing could leave even if a side were misconfigured.

    python tools/ros2_check.py TEABUD_BINARY RECORDING [--topic teabud/poses]
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

# Cyclone reads its configuration from the environment when the first entity is created.
os.environ["CYCLONEDDS_URI"] = (
    "<CycloneDDS><Domain Id='any'><General><Interfaces>"
    "<NetworkInterface name='lo'/></Interfaces>"
    "<AllowMulticast>false</AllowMulticast></General>"
    "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>"
    "<Peers><Peer address='127.0.0.1'/></Peers></Discovery></Domain></CycloneDDS>"
)

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import array, float64, int32, sequence, uint32  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402


# The message definitions, written from the ROS 2 .msg files (field order and types).
@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
class PoseArray(IdlStruct, typename="geometry_msgs::msg::dds_::PoseArray_"):
    header: Header
    poses: sequence[Pose]


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
class ObjectHypothesis(IdlStruct, typename="vision_msgs::msg::dds_::ObjectHypothesis_"):
    class_id: str
    score: float64


@dataclass
class ObjectHypothesisWithPose(
    IdlStruct, typename="vision_msgs::msg::dds_::ObjectHypothesisWithPose_"
):
    hypothesis: ObjectHypothesis
    pose: PoseWithCovariance


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class BoundingBox3D(IdlStruct, typename="vision_msgs::msg::dds_::BoundingBox3D_"):
    center: Pose
    size: Vector3


@dataclass
class Detection3D(IdlStruct, typename="vision_msgs::msg::dds_::Detection3D_"):
    header: Header
    results: sequence[ObjectHypothesisWithPose]
    bbox: BoundingBox3D
    id: str


@dataclass
class Detection3DArray(IdlStruct, typename="vision_msgs::msg::dds_::Detection3DArray_"):
    header: Header
    detections: sequence[Detection3D]


def close(a, b, tol=1e-9):
    return all(math.isclose(x, y, rel_tol=0, abs_tol=tol) for x, y in zip(a, b, strict=True))


def stamp_ns(h):
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def check_frame(rec, msgs, frame_ids):
    """Problems of one frame's messages against its JSON record (empty: equal)."""
    problems = []
    targets = [b for b in rec["buds"] if b["target"] and b["pose"] is not None]
    want_frame = frame_ids[rec["frame"]]
    poses, picking, dets = msgs
    for name, m in (("poses", poses), ("picking", picking), ("detections", dets)):
        if stamp_ns(m.header) != rec["capture_unix_ns"]:
            problems.append(f"{name}: stamp {stamp_ns(m.header)} != {rec['capture_unix_ns']}")
        if m.header.frame_id != want_frame:
            problems.append(f"{name}: frame_id {m.header.frame_id!r} != {want_frame!r}")
    if not (len(poses.poses) == len(picking.poses) == len(dets.detections) == len(targets)):
        problems.append(
            f"{len(targets)} targets, messages hold {len(poses.poses)} / {len(picking.poses)}"
            f" / {len(dets.detections)}"
        )
        return problems
    for i, (b, p, k, d) in enumerate(zip(targets, poses.poses, picking.poses, dets.detections)):
        w, x, y, z = b["pose"]["quaternion"]
        q = (x, y, z, w)
        for what, pose, at in (("pose", p, "origin"), ("picking", k, "picking_point")):
            got = (pose.position.x, pose.position.y, pose.position.z)
            if not close(got, b["pose"][at]):
                problems.append(f"target {i} {what}: position {got} != {b['pose'][at]}")
            o = pose.orientation
            if not close((o.x, o.y, o.z, o.w), q):
                problems.append(f"target {i} {what}: orientation != {q}")
        want_id = str(b["track_id"] if b.get("track_id") is not None else b["id"])
        h = d.results[0].hypothesis
        score = b["confidence"] if b.get("confidence") is not None else b["score"]
        if d.id != want_id or h.class_id != b["class"] or not close([h.score], [score], 1e-6):
            problems.append(
                f"target {i}: detection {d.id!r} {h.class_id!r} {h.score} != "
                f"{want_id!r} {b['class']!r} {score}"
            )
        c = d.results[0].pose.pose.position
        if not close((c.x, c.y, c.z), b["pose"]["origin"]):
            problems.append(f"target {i}: detection pose != origin")
    return problems


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("teabud")
    ap.add_argument("recording")
    ap.add_argument("--topic", default="teabud/poses")
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args()

    dp = DomainParticipant(args.domain)
    qos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepAll)
    readers = [
        DataReader(dp, Topic(dp, f"rt/{args.topic}", PoseArray), qos=qos),
        DataReader(dp, Topic(dp, f"rt/{args.topic}/picking", PoseArray), qos=qos),
        DataReader(dp, Topic(dp, f"rt/{args.topic}/detections", Detection3DArray), qos=qos),
    ]
    frame_ids = {"camera": "camera_color_optical_frame", "base": "base_link"}
    # Tracking on (the default: only confirmed tracks are targets), then off (every verified
    # pose is a target), so that most buds are checked, not only a short recording's tracks.
    for extra in ([], ["--track-enabled", "false"]):
        check_replay(args, readers, frame_ids, extra)


def check_replay(args, readers, frame_ids, extra):
    """One replay published and read back; exits on a difference."""
    with tempfile.TemporaryDirectory() as tmp:
        jsonl = os.path.join(tmp, "poses.jsonl")
        cmd = [
            args.teabud, "replay", args.recording, "--quiet",
            "--output", f"jsonl:{jsonl}", "--output", f"ros2:{args.topic}",
            "--ros2-domain-id", str(args.domain),
            "--ros2-interfaces", "127.0.0.1",
            "--ros2-wait-subscriber-ms", "20000",
            *extra,
        ]  # fmt: skip
        got = [[], [], []]
        proc = subprocess.Popen(cmd)
        deadline = time.monotonic() + args.timeout
        drained_after = None
        while time.monotonic() < deadline:
            for r, g in zip(readers, got):
                # Valid samples only: the writer's end (unregistering) comes as an invalid one.
                g.extend(m for m in r.take(N=100) if isinstance(m, (PoseArray, Detection3DArray)))
            if proc.poll() is not None:
                # The writer's last packets may still be in flight: read on a little.
                drained_after = drained_after or time.monotonic() + 1.0
                if time.monotonic() > drained_after:
                    break
            time.sleep(0.01)
        else:
            proc.kill()
            sys.exit(f"teabud did not finish within {args.timeout} s")
        if proc.returncode != 0:
            sys.exit(f"teabud replay failed (exit {proc.returncode}): {' '.join(cmd)}")
        records = [json.loads(line) for line in open(jsonl)]

    counts = [len(g) for g in got]
    print(
        f"{' '.join(extra) or 'tracking on'}: {len(records)} frames in the JSON Lines sink; received {counts[0]} PoseArray, "
        f"{counts[1]} picking PoseArray, {counts[2]} Detection3DArray"
    )
    if any(c != len(records) for c in counts):
        for name, g in zip(("poses", "picking", "detections"), got):
            print(name, "stamps:", [stamp_ns(m.header) for m in g])
        print("records:", [r["capture_unix_ns"] for r in records])
        sys.exit("FAIL: not every frame's messages arrived once")
    problems = []
    targets = 0
    for i, rec in enumerate(records):
        msgs = [g[i] for g in got]
        targets += len(msgs[0].poses)
        problems += [f"frame {rec['index']}: {p}" for p in check_frame(rec, msgs, frame_ids)]
    if problems:
        print("\n".join(problems[:20]))
        sys.exit(f"FAIL: {len(problems)} differences between the ROS 2 messages and the records")
    print(
        f"OK ({' '.join(extra) or 'tracking on'}): {len(records)} frames, {targets} target poses"
        " equal to the JSON Lines records"
    )


if __name__ == "__main__":
    main()
