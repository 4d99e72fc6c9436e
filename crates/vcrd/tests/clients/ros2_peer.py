"""An independent ROS 2 peer for vcrd's tests: Eclipse Cyclone DDS (its Python binding) with
the ROS 2 message types declared here from their .msg files, under their DDS names
(`sensor_msgs::msg::dds_::JointState_` on topic `rt/<ns>/joint_states`). It knows nothing of
vcr but the topics in the README.

    ros2_peer.py --domain D --namespaces m1[,m2,...] [--drive] [--estop] [--seconds S]

Prints one JSON object: per namespace what it saw (joint names, the URDF's joints, frames on
/tf, diagnostics, message rates and bytes per second), and with --drive how far the real
machine's boom moved while it published a Twist upward.
"""

import argparse
import json
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as t
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32
    nanosec: t.uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header
    name: t.sequence[str]
    position: t.sequence[t.float64]
    velocity: t.sequence[t.float64]
    effort: t.sequence[t.float64]


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: t.float64
    y: t.float64
    z: t.float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64
    y: t.float64
    z: t.float64
    w: t.float64


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3
    rotation: Quaternion


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header
    child_frame_id: str
    transform: Transform


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: t.sequence[TransformStamped]


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str


@dataclass
class Bool(IdlStruct, typename="std_msgs::msg::dds_::Bool_"):
    data: bool


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str
    value: str


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: t.byte
    name: str
    message: str
    hardware_id: str
    values: t.sequence[KeyValue]


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header
    status: t.sequence[DiagnosticStatus]


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


def qos(depth, transient=False):
    # ROS 2's default profile (reliable, keep last), latched for robot_description.
    durability = Policy.Durability.TransientLocal if transient else Policy.Durability.Volatile
    return Qos(
        Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
        Policy.History.KeepLast(depth),
        durability,
    )


class Machine:
    def __init__(self, dp, ns, tf_frames):
        self.ns = ns
        self.readers = {
            which: DataReader(dp, Topic(dp, f"rt/{ns}/{topic}", JointState), qos=qos(10))
            for which, topic in [
                ("real", "joint_states"),
                ("virtual", "virtual/joint_states"),
                ("predicted", "predicted/joint_states"),
            ]
        }
        self.description = DataReader(
            dp, Topic(dp, f"rt/{ns}/robot_description", String), qos=qos(1, transient=True)
        )
        self.twist = DataWriter(dp, Topic(dp, f"rt/{ns}/cmd_vel", Twist), qos=qos(10))
        self.estop = DataWriter(dp, Topic(dp, f"rt/{ns}/estop", Bool), qos=qos(10))
        self.tf_frames = tf_frames
        self.urdf = None
        self.counts = {k: 0 for k in self.readers}
        self.bytes = {k: 0 for k in self.readers}
        self.names = None
        self.latest = {}
        self.diagnostics = {}

    def poll(self):
        for which, r in self.readers.items():
            for s in r.take(N=100):
                if not isinstance(s, JointState):
                    continue
                self.counts[which] += 1
                self.bytes[which] += len(s.serialize())
                self.names = list(s.name)
                self.latest[which] = dict(zip(s.name, s.position))
        for s in self.description.take(N=10):
            if isinstance(s, String):
                self.urdf = s.data

    def urdf_joints(self):
        """Each joint of the URDF, and whether it is a mimic joint."""
        root = ET.fromstring(self.urdf)
        return {j.get("name"): j.find("mimic") is not None for j in root.findall("joint")}

    def urdf_parents(self):
        """Each link's parent link in the URDF."""
        root = ET.fromstring(self.urdf)
        return {j.find("child").get("link"): j.find("parent").get("link")
                for j in root.findall("joint")}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--namespaces", required=True)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--drive", action="store_true")
    ap.add_argument("--estop", action="store_true")
    ap.add_argument("--timeout", type=float, default=90.0)
    a = ap.parse_args()

    dp = DomainParticipant(a.domain)
    tf_frames = set()
    tf_reader = DataReader(dp, Topic(dp, "rt/tf", TFMessage), qos=qos(100))
    diag_reader = DataReader(dp, Topic(dp, "rt/diagnostics", DiagnosticArray), qos=qos(10))
    machines = [Machine(dp, ns, tf_frames) for ns in a.namespaces.split(",")]
    tf_bytes = {m.ns: 0 for m in machines}
    tf_count = {m.ns: 0 for m in machines}
    diag_bytes = {m.ns: 0 for m in machines}

    def poll():
        for s in tf_reader.take(N=100):
            if not isinstance(s, TFMessage):
                continue
            owner = s.transforms[0].child_frame_id.split("/")[0] if s.transforms else ""
            if owner in tf_bytes:
                tf_bytes[owner] += len(s.serialize())
                tf_count[owner] += 1
            for tr in s.transforms:
                tf_frames.add((tr.header.frame_id, tr.child_frame_id))
        for s in diag_reader.take(N=100):
            if not isinstance(s, DiagnosticArray):
                continue
            for st in s.status:
                m = next((m for m in machines if m.ns == st.hardware_id), None)
                if m is not None:
                    m.diagnostics[st.name] = {"level": int(st.level), "message": st.message}
            if s.status and s.status[0].hardware_id in diag_bytes:
                diag_bytes[s.status[0].hardware_id] += len(s.serialize())
        for m in machines:
            m.poll()

    # Wait until every machine has been seen with its description and real joint states.
    deadline = time.monotonic() + a.timeout
    while time.monotonic() < deadline:
        poll()
        if all(m.urdf and "real" in m.latest for m in machines):
            break
        time.sleep(0.02)
    else:
        print(json.dumps({"error": "not every machine was seen",
                          "seen": [m.ns for m in machines if "real" in m.latest]}))
        return 1

    # Count rates and bytes over a measured window.
    for m in machines:
        m.counts = {k: 0 for k in m.counts}
        m.bytes = {k: 0 for k in m.bytes}
    for k in tf_bytes:
        tf_bytes[k] = tf_count[k] = diag_bytes[k] = 0
    start = time.monotonic()
    while time.monotonic() - start < a.seconds:
        poll()
        time.sleep(0.01)
    window = time.monotonic() - start

    report = {"window_s": window, "machines": {}}
    for m in machines:
        report["machines"][m.ns] = {
            "joint_names": m.names,
            "urdf_joints": m.urdf_joints(),
            "urdf_parents": m.urdf_parents(),
            "rates_hz": {k: v / window for k, v in m.counts.items()},
            "tf_hz": tf_count[m.ns] / window,
            "bytes_per_s": {
                **{f"{k}/joint_states": v / window for k, v in m.bytes.items()},
                "tf": tf_bytes[m.ns] / window,
                "diagnostics": diag_bytes[m.ns] / window,
            },
            "frames": sorted(c for p, c in tf_frames if c.startswith(m.ns + "/")),
            "parents": {c: p for p, c in tf_frames if c.startswith(m.ns + "/")},
            "diagnostics": m.diagnostics,
        }

    m = machines[0]

    def matched(writer):
        # A volatile sample written before the daemon's subscription matched is lost.
        end = time.monotonic() + a.timeout
        while time.monotonic() < end:
            if writer.get_publication_matched_status().current_count > 0:
                return True
            time.sleep(0.02)
        return False

    if a.drive:
        if not matched(m.twist):
            print(json.dumps({"error": "the daemon never subscribed to cmd_vel"}))
            return 1
        before = m.latest["real"]["boom_joint"]
        # A released deadman first (a zero twist), then fingertip up at 5 cm/s for 3 s, at
        # 50 Hz as teleop nodes publish, then a zero twist to let go.
        m.twist.write(Twist(Vector3(0.0, 0.0, 0.0), Vector3(0.0, 0.0, 0.0)))
        time.sleep(0.1)
        end = time.monotonic() + 3.0
        # Nothing else is done meanwhile: a gap of more than the daemon's stale-input time
        # (100 ms) stops the machine until the deadman is released again.
        while time.monotonic() < end:
            m.twist.write(Twist(Vector3(0.0, 0.0, 0.05), Vector3(0.0, 0.0, 0.0)))
            time.sleep(0.02)
        m.twist.write(Twist(Vector3(0.0, 0.0, 0.0), Vector3(0.0, 0.0, 0.0)))
        # The real machine's telemetry lags by the link's delay: wait for it to settle.
        settle = time.monotonic() + 2.0
        while time.monotonic() < settle:
            poll()
            time.sleep(0.02)
        report["boom_moved_rad"] = m.latest["real"]["boom_joint"] - before
        report["boom_before_rad"] = before
    if a.estop:
        if not matched(m.estop):
            print(json.dumps({"error": "the daemon never subscribed to estop"}))
            return 1
        m.estop.write(Bool(True))
        end = time.monotonic() + 30.0
        name = f"vcrd/{m.ns}: safety"
        while time.monotonic() < end:
            poll()
            if m.diagnostics.get(name, {}).get("message") == "E-STOP latched":
                break
            time.sleep(0.02)
        report["safety_after_estop"] = m.diagnostics.get(name)
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
