"""An independent ROS 2-style peer for towline's real-world path.

It plays a motion-capture driver and a robot the way a stock ROS 2 stack
behind zenoh-bridge-ros2dds would: it publishes geometry_msgs/msg/PoseStamped
(CDR, encoded by pycdr2) for every body, and decodes the
geometry_msgs/msg/Twist commands the server publishes on <robot>/cmd_vel,
asserting their values. No towline code is used here: only the
eclipse-zenoh and pycdr2 packages from PyPI.

Exit 0 when the expected command arrived (3 times), 1 otherwise.
"""

import argparse
import json
import math
import sys
import threading
import time
from dataclasses import dataclass

import zenoh
from pycdr2 import IdlStruct
from pycdr2.types import float64, int32, uint32


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs/msg/Vector3"):
    x: float64
    y: float64
    z: float64


@dataclass
class Twist(IdlStruct, typename="geometry_msgs/msg/Twist"):
    linear: Vector3
    angular: Vector3


@dataclass
class Time(IdlStruct, typename="builtin_interfaces/msg/Time"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs/msg/Header"):
    stamp: Time
    frame_id: str


@dataclass
class Point(IdlStruct, typename="geometry_msgs/msg/Point"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs/msg/Quaternion"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Pose(IdlStruct, typename="geometry_msgs/msg/Pose"):
    position: Point
    orientation: Quaternion


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs/msg/PoseStamped"):
    header: Header
    pose: Pose


def pose_bytes(x, y, yaw, frame):
    now = time.time()
    msg = PoseStamped(
        header=Header(stamp=Time(sec=int(now), nanosec=int((now % 1) * 1e9)), frame_id=frame),
        pose=Pose(
            position=Point(x=x, y=y, z=0.0),
            orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
        ),
    )
    data = msg.serialize()
    assert data[:4] == b"\x00\x01\x00\x00", "pycdr2 should write the CDR little-endian header"
    return data


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True, help="zenoh endpoint of the towline server")
    ap.add_argument("--pose", action="append", default=[], help="KEY=x,y,yaw to publish at 50 Hz")
    ap.add_argument("--frame", default="world")
    ap.add_argument("--cmd-key", required=True)
    ap.add_argument("--expect", required=True, help="forward,lateral,yaw_rate the server should send")
    ap.add_argument("--timeout", type=float, default=30.0)
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)

    poses = []
    for p in args.pose:
        key, values = p.split("=")
        x, y, yaw = (float(v) for v in values.split(","))
        poses.append((session.declare_publisher(key), x, y, yaw))

    expect = [float(v) for v in args.expect.split(",")]
    seen = {"all": 0, "match": 0, "bad": []}
    done = threading.Event()

    def on_twist(sample):
        t = Twist.deserialize(bytes(sample.payload.to_bytes()))
        values = [t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z]
        seen["all"] += 1
        if not all(math.isfinite(v) for v in values) or values[2] or values[3] or values[4]:
            seen["bad"].append(values)
        if all(abs(a - b) < 1e-6 for a, b in zip([t.linear.x, t.linear.y, t.angular.z], expect)):
            seen["match"] += 1
            if seen["match"] >= 3:
                done.set()

    sub = session.declare_subscriber(args.cmd_key, on_twist)
    deadline = time.time() + args.timeout
    while not done.is_set() and time.time() < deadline:
        for pub, x, y, yaw in poses:
            pub.put(pose_bytes(x, y, yaw, args.frame))
        time.sleep(0.02)
    # Keep the mocap alive a little longer so the server can wind down.
    for _ in range(10):
        for pub, x, y, yaw in poses:
            pub.put(pose_bytes(x, y, yaw, args.frame))
        time.sleep(0.02)
    sub.undeclare()
    session.close()
    if seen["bad"]:
        print(f"malformed twists: {seen['bad'][:3]}", file=sys.stderr)
        return 1
    if not done.is_set():
        print(f"expected twist {expect} not seen 3 times ({seen['all']} twists received)", file=sys.stderr)
        return 1
    print(f"ok: {seen['all']} twists decoded, {seen['match']} matching {expect}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
