"""An independent UDP client for vcr's robot link, written from docs/protocol.md alone.

It plays a program on the same host that tries to drive the robot: it binds a socket, prints
its port, waits for the robot's first telemetry, then commands the swing to a target for a
while, and prints what the telemetry said as one JSON line. The frames are built here from
the specification (COBS, zlib's CRC-32, and for version 2 the `cryptography` package's
ChaCha20-Poly1305), so a test that uses it checks vcr against someone else's implementation.

Modes:
  plain     version-1 frames (what anyone on the network can send)
  sealed    version-2 frames with --key (what the daemon sends)
  replay    sealed commands to --target, then to 0 for a while, then the first batch again,
            as an eavesdropper who recorded them and spoofs the sender's address would (from
            the same socket: a robot told its peer drops other addresses before any check)
"""

import argparse
import json
import socket
import struct
import sys
import time
import zlib

VERSION, AUTH_VERSION = 1, 2
COMMAND, TELEMETRY = 1, 2
ENABLE = 1


def cobs_encode(data: bytes) -> bytes:
    out, block = bytearray(), bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block = bytearray()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out += block
                block = bytearray()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    out, i = bytearray(), 0
    while i < len(data):
        code = data[i]
        if code == 0:
            raise ValueError("zero in COBS data")
        out += data[i + 1 : i + code]
        i += code
        if code < 255 and i < len(data):
            out.append(0)
    return bytes(out)


class Codec:
    """One end of the link: plain, or sealed with a key in one direction."""

    def __init__(self, key: bytes | None, sends: int):
        self.key, self.sends = key, sends
        self.counter = time.time_ns() // 1000
        if key is not None:
            from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

            self.aead = ChaCha20Poly1305(key)

    @staticmethod
    def nonce(direction: int, counter: int) -> bytes:
        return bytes([direction, 0, 0, 0]) + struct.pack("<Q", counter)

    def encode(self, kind: int, payload: bytes) -> bytes:
        if self.key is None:
            raw = bytes([VERSION, kind]) + payload
        else:
            header = bytes([AUTH_VERSION, kind]) + struct.pack("<Q", self.counter)
            sealed = self.aead.encrypt(self.nonce(self.sends, self.counter), payload, header)
            self.counter += 1
            raw = header + sealed
        raw += struct.pack("<I", zlib.crc32(raw))
        return cobs_encode(raw) + b"\0"

    def decode(self, datagram: bytes):
        """(kind, payload) or None for anything that does not check."""
        try:
            raw = cobs_decode(datagram.rstrip(b"\0"))
        except ValueError:
            return None
        if len(raw) < 6 or zlib.crc32(raw[:-4]) != struct.unpack("<I", raw[-4:])[0]:
            return None
        body = raw[:-4]
        if self.key is None:
            return (body[1], body[2:]) if body[0] == VERSION else None
        if body[0] != AUTH_VERSION or len(body) < 26:
            return None
        (counter,) = struct.unpack("<Q", body[2:10])
        try:
            plain = self.aead.decrypt(self.nonce(1 - self.sends, counter), body[10:], body[:10])
        except Exception:
            return None
        return body[1], plain


def command(seq: int, swing_rad: float, strokes) -> bytes:
    p = struct.pack("<IQB3x", seq, time.monotonic_ns() // 1000, ENABLE)
    p += struct.pack("<ff", swing_rad, 0.0)
    for s in strokes:
        p += struct.pack("<ff", s, 0.0)
    return p


def telemetry(payload: bytes):
    swing = struct.unpack("<f", payload[36:40])[0]
    strokes = [struct.unpack("<f", payload[44 + 16 * k : 48 + 16 * k])[0] for k in range(4)]
    return swing, strokes


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mode", choices=["plain", "sealed", "replay"], required=True)
    ap.add_argument("--key", help="64 hex digits")
    ap.add_argument("--target", type=float, default=0.5)
    ap.add_argument("--seconds", type=float, default=5.0, help="the most each phase lasts")
    a = ap.parse_args()
    key = bytes.fromhex(a.key) if a.key else None
    # The daemon's direction is 0 (daemon -> robot).
    codec = Codec(key if a.mode != "plain" else None, sends=0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    print(sock.getsockname()[1], flush=True)

    sock.settimeout(30.0)
    robot, strokes, swing, telemetry_seen = None, None, None, 0
    # The robot speaks first (it is given this port). Its telemetry decodes only with the
    # right key (or none where it has none); with a wrong one, go on after 2 s regardless.
    data, robot = sock.recvfrom(2048)
    give_up = time.monotonic() + 2.0
    while strokes is None and time.monotonic() < give_up:
        got = codec.decode(data)
        if got and got[0] == TELEMETRY:
            swing, strokes = telemetry(got[1])
            telemetry_seen += 1
        else:
            data, _ = sock.recvfrom(2048)
    strokes = strokes or [0.1, 0.1, 0.1, 0.1]
    start_swing = swing

    def drive(target: float, seconds: float, record=None, sender=sock):
        """Commands the swing to `target` until the telemetry shows it there, or `seconds`."""
        nonlocal swing, telemetry_seen
        seq = 0
        end = time.monotonic() + seconds
        sock.settimeout(0.005)
        while time.monotonic() < end and (swing is None or abs(swing - target) > 0.02):
            frame = codec.encode(COMMAND, command(seq, target, strokes))
            seq += 1
            if record is not None:
                record.append(frame)
            sender.sendto(frame, robot)
            try:
                while True:
                    data, _ = sock.recvfrom(2048)
                    got = codec.decode(data)
                    if got and got[0] == TELEMETRY:
                        swing, _ = telemetry(got[1])
                        telemetry_seen += 1
            except (socket.timeout, BlockingIOError):
                pass

    def listen(seconds: float):
        nonlocal swing, telemetry_seen
        end = time.monotonic() + seconds
        sock.settimeout(0.01)
        while time.monotonic() < end:
            try:
                data, _ = sock.recvfrom(2048)
            except socket.timeout:
                continue
            got = codec.decode(data)
            if got and got[0] == TELEMETRY:
                swing, _ = telemetry(got[1])
                telemetry_seen += 1

    result = {"start_swing_rad": start_swing}
    if a.mode == "replay":
        recorded = []
        drive(a.target, a.seconds, record=recorded)
        result["driven_swing_rad"] = swing
        drive(0.0, a.seconds)
        result["returned_swing_rad"] = swing
        end = time.monotonic() + a.seconds
        for frame in recorded:
            sock.sendto(frame, robot)
            time.sleep(0.002)
            if time.monotonic() > end:
                break
        listen(1.0)
    else:
        drive(a.target, a.seconds)
        listen(0.5)
    result["swing_rad"] = swing
    result["telemetry"] = telemetry_seen
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
