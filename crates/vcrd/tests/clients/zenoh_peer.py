"""Eclipse Zenoh's own Python binding as an independent member of vcr's fleet.

`router ENDPOINT [CONNECT...]`: a Zenoh router listening on ENDPOINT (and connecting to the
others), until its standard input closes; prints `ready` once it listens.

`watch ENDPOINT MACHINE SECONDS`: a client of the router at ENDPOINT that, for SECONDS, lists
the machines' liveliness tokens and asks each for its announcement, listens to MACHINE's
telemetry, and sends forged, replayed and reflected command frames on MACHINE's key
expression; prints one JSON object of what it saw and sent.
"""

import json
import os
import sys
import threading
import time

import zenoh


def config(mode, listen=(), connect=()):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def router(endpoint, connect):
    session = zenoh.open(config("router", [endpoint], connect))
    print("ready", flush=True)
    sys.stdin.read()
    session.close()


def watch(endpoint, machine, seconds):
    session = zenoh.open(config("client", connect=[endpoint]))
    seen = {"machines": [], "announcements": [], "telemetry": 0, "commands_heard": 0,
            "sent_replayed": 0, "sent_reflected": 0, "sent_forged": 0}
    commands, telemetry = [], []
    lock = threading.Lock()

    def on_command(sample):
        with lock:
            commands.append(bytes(sample.payload.to_bytes()))
            seen["commands_heard"] += 1

    def on_telemetry(sample):
        with lock:
            telemetry.append((str(sample.key_expr), bytes(sample.payload.to_bytes())))
            seen["telemetry"] += 1

    s1 = session.declare_subscriber(f"vcr/link/{machine}/cmd/*", on_command)
    s2 = session.declare_subscriber(f"vcr/link/{machine}/tel/*", on_telemetry)
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for reply in session.liveliness().get("vcr/alive/**", timeout=1.0):
            if reply.ok is not None:
                name = str(reply.ok.key_expr)[len("vcr/alive/"):]
                if name not in seen["machines"]:
                    seen["machines"].append(name)
        for reply in session.get("vcr/info/**", timeout=1.0):
            if reply.ok is not None:
                a = json.loads(bytes(reply.ok.payload.to_bytes()))
                seen["announcements"].append(a)
        with lock:
            cmds, tels = list(commands[-3:]), list(telemetry[-3:])
        # Every station's key on the machine: the frames another member can see, sent again.
        for station_key in {f"vcr/link/{machine}/cmd/{k.rsplit('/', 1)[1]}" for k, _ in tels}:
            for c in cmds:
                session.put(station_key, c)
                seen["sent_replayed"] += 1
            for _, t in tels:
                session.put(station_key, t)
                seen["sent_reflected"] += 1
            forged = bytearray(cmds[-1]) if cmds else bytearray(os.urandom(60))
            # One byte changed, never to the frame delimiter 0 (which would make it two).
            forged[len(forged) // 2] = (forged[len(forged) // 2] ^ 0x40) or 0x41
            session.put(station_key, bytes(forged))
            seen["sent_forged"] += 1
        time.sleep(0.2)
    s1.undeclare()
    s2.undeclare()
    session.close()
    print(json.dumps(seen), flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "router":
        router(sys.argv[2], sys.argv[3:])
    elif sys.argv[1] == "watch":
        watch(sys.argv[2], sys.argv[3], float(sys.argv[4]))
    else:
        sys.exit(f"unknown command {sys.argv[1]}")
