"""A depth camera's ROS 2 driver and the machine's joint states, for `vcrd depth-site`'s tests:
Eclipse Cyclone DDS (its Python binding) publishing `sensor_msgs/Image` (16UC1, millimetres,
REP 118), `sensor_msgs/CameraInfo` and `sensor_msgs/JointState` under their DDS names, with
the topics a RealSense driver uses. The depth is a file of little-endian uint16 millimetres.

    depth_camera.py --domain D --depth FILE --width W --height H --k FX,FY,CX,CY
                    --joints '{"name": position, ...}' [--rate HZ] [--seconds S] [--colour-at N]
                    [--eye X,Y,Z --target X,Y,Z]

With --colour-at N, the N-th image published on the depth topic is a small `rgb8` one (a
wrongly wired driver). With --eye and --target (in the machine's base frame, +y up), the
camera's pose is latched on `/tf_static` as a RealSense driver and a static transform publisher
state it: `base_link -> camera_link` (REP 103, x along the view) and `camera_link ->
depth_optical_frame` (rpy -90°, 0, -90°). Prints one JSON object: what it published.
"""

import argparse
import json
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as t
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic

from ros2_peer import (Header, JointState, Quaternion, TFMessage, Time, Transform,
                       TransformStamped, Vector3, qos)


@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: t.uint32
    width: t.uint32
    encoding: str
    is_bigendian: t.uint8
    step: t.uint32
    data: t.sequence[t.uint8]


@dataclass
class RegionOfInterest(IdlStruct, typename="sensor_msgs::msg::dds_::RegionOfInterest_"):
    x_offset: t.uint32
    y_offset: t.uint32
    height: t.uint32
    width: t.uint32
    do_rectify: bool


@dataclass
class CameraInfo(IdlStruct, typename="sensor_msgs::msg::dds_::CameraInfo_"):
    header: Header
    height: t.uint32
    width: t.uint32
    distortion_model: str
    d: t.sequence[t.float64]
    k: t.array[t.float64, 9]
    r: t.array[t.float64, 9]
    p: t.array[t.float64, 12]
    binning_x: t.uint32
    binning_y: t.uint32
    roi: RegionOfInterest


def sensor_qos():
    # The sensor-data profile camera drivers publish images with: best effort, keep last 5.
    return Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))


def header(frame_id):
    now = time.time()
    return Header(stamp=Time(sec=int(now), nanosec=int((now % 1) * 1e9)), frame_id=frame_id)


def base_from_optical(eye, target):
    """The optical frame (z along the view, x right, y down) of a camera at `eye` looking at
    `target`, with the base frame's +y up: rotation matrix and translation."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return Rotation.from_matrix(np.column_stack([x, y, z])), eye


def stamped(parent, child, rotation, translation):
    qx, qy, qz, qw = rotation.as_quat()
    return TransformStamped(
        header=header(parent), child_frame_id=child,
        transform=Transform(translation=Vector3(*(float(v) for v in translation)),
                            rotation=Quaternion(float(qx), float(qy), float(qz), float(qw))))


def tf_static(eye, target, frame):
    r_base_optical, t_base_optical = base_from_optical(eye, target)
    # ROS's rpy is fixed-axis x, y, z: SciPy's lower-case "xyz".
    r_link_optical = Rotation.from_euler("xyz", [-90.0, 0.0, -90.0], degrees=True)
    r_base_link = r_base_optical * r_link_optical.inv()
    return TFMessage(transforms=[
        stamped("base_link", "camera_link", r_base_link, t_base_optical),
        stamped("camera_link", frame, r_link_optical, [0.0, 0.0, 0.0]),
    ])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--depth", required=True)
    ap.add_argument("--width", type=int, required=True)
    ap.add_argument("--height", type=int, required=True)
    ap.add_argument("--k", required=True)
    ap.add_argument("--joints", required=True)
    ap.add_argument("--rate", type=float, default=15.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--colour-at", type=int, default=0)
    ap.add_argument("--eye")
    ap.add_argument("--target")
    a = ap.parse_args()

    fx, fy, cx, cy = (float(v) for v in a.k.split(","))
    joints = json.loads(a.joints)
    with open(a.depth, "rb") as f:
        depth = f.read()
    assert len(depth) == 2 * a.width * a.height, "the depth file is not W*H uint16"

    dp = DomainParticipant(a.domain)
    frame = "depth_optical_frame"
    image_w = DataWriter(dp, Topic(dp, "rt/camera/depth/image_rect_raw", Image), qos=sensor_qos())
    info_w = DataWriter(dp, Topic(dp, "rt/camera/depth/camera_info", CameraInfo), qos=qos(5))
    joints_w = DataWriter(dp, Topic(dp, "rt/joint_states", JointState), qos=qos(10))
    writers = [image_w, info_w, joints_w]
    if a.eye:
        # Latched: a depth site that joins later still gets it.
        tf_w = DataWriter(dp, Topic(dp, "rt/tf_static", TFMessage), qos=qos(1, transient=True))
        point = lambda s: np.array([float(v) for v in s.split(",")])
        tf_w.write(tf_static(point(a.eye), point(a.target), frame))
        writers.append(tf_w)

    def info():
        return CameraInfo(
            header=header(frame), height=a.height, width=a.width,
            distortion_model="plumb_bob", d=[0.0] * 5,
            k=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            binning_x=0, binning_y=0,
            roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )

    def joint_state():
        return JointState(header=header(""), name=list(joints), position=list(joints.values()),
                          velocity=[], effort=[])

    # Publish once the depth site reads every topic: an image sent before discovery has
    # matched it is lost (best effort, volatile), and the test counts the colour one; the
    # camera's pose is on its way once its topic has matched.
    give_up = time.monotonic() + a.seconds
    while not all(w.get_matched_subscriptions() for w in writers):
        if time.monotonic() > give_up:
            raise SystemExit("no depth site subscribed to the camera's topics")
        time.sleep(0.05)
    published = {"images": 0, "camera_infos": 0, "joint_states": 0, "colour": 0}
    start = time.monotonic()
    next_image = start
    while time.monotonic() - start < a.seconds:
        joints_w.write(joint_state())
        published["joint_states"] += 1
        now = time.monotonic()
        if now >= next_image:
            next_image += 1.0 / a.rate
            info_w.write(info())
            published["camera_infos"] += 1
            # Stamped after the joint state just written: the frame's joints are 0-20 ms old.
            h = header(frame)
            if published["images"] + published["colour"] + 1 == a.colour_at:
                image_w.write(Image(header=h, height=4, width=4, encoding="rgb8",
                                    is_bigendian=0, step=12, data=[0] * 48))
                published["colour"] += 1
            else:
                image_w.write(Image(header=h, height=a.height, width=a.width, encoding="16UC1",
                                    is_bigendian=0, step=2 * a.width, data=depth))
                published["images"] += 1
        time.sleep(0.02)
    print(json.dumps({"published": published}))


if __name__ == "__main__":
    main()
