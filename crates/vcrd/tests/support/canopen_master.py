"""python `canopen` as the SDO client of a node served by vcr (the other direction of the
CANopen tests): reads the device type (expedited) and name (segmented), writes a string past a
segment and reads it back, reads a missing object, and prints what it got as one JSON line."""

import json
import sys

import canopen
from canopen_bus import connect


def main():
    channel, eds, node_id = sys.argv[1], sys.argv[2], int(sys.argv[3])
    network = connect(channel)
    node = canopen.RemoteNode(node_id, eds)
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = 5.0
    out = {
        "device_type": node.sdo.upload(0x1000, 0).hex(),
        "name": node.sdo.upload(0x1008, 0).decode(),
    }
    note = b"arm cylinder, Temposonics sensor"
    node.sdo.download(0x2000, 0, note)
    out["note"] = node.sdo.upload(0x2000, 0).decode()
    try:
        node.sdo.upload(0x5FFF, 0)
        out["missing"] = None
    except canopen.SdoAbortedError as e:
        out["missing"] = e.code
    print(json.dumps(out), flush=True)
    network.disconnect()


if __name__ == "__main__":
    main()
