"""An independent listener for the service manager's notification protocol (sd_notify): binds a
datagram socket at the path it is given, as systemd does for NOTIFY_SOCKET, and prints each
field of each datagram on its own line as `SECONDS FIELD=VALUE` (monotonic seconds of arrival).
It says `listening` first, and ends when stdin closes."""

import os
import select
import socket
import sys
import time

path = sys.argv[1]
if os.path.exists(path):
    os.unlink(path)
s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
s.bind(path)
print("listening", flush=True)
while True:
    ready, _, _ = select.select([s, sys.stdin], [], [])
    if sys.stdin in ready and not sys.stdin.readline():
        break
    if s in ready:
        data = s.recv(65536)
        t = time.monotonic()
        for field in data.decode("utf-8", "replace").split("\n"):
            if field:
                print(f"{t:.3f} {field}", flush=True)
