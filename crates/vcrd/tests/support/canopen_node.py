"""A CANopen node from an EDS, by the python `canopen` package on python-can's slcan interface:
the independent end of the CANopen master's tests. Prints one JSON line per event on stdout
(ready, every SDO write it takes, every NMT state change) and takes commands on stdin:
`heartbeat MS`, `silence` (stop the heartbeat), `quit`."""

import json
import sys
import time

import canopen
from canopen_bus import connect


def say(**event):
    print(json.dumps(event), flush=True)


def main():
    channel, eds, node_id = sys.argv[1], sys.argv[2], int(sys.argv[3])
    network = connect(channel)
    node = canopen.LocalNode(node_id, eds)
    network.add_node(node)

    def written(index, subindex, od, data):
        say(event="write", index=index, sub=subindex, data=data.hex())

    node.add_write_callback(written)

    def nmt(can_id, data, timestamp):
        command, addressed = data[0], data[1]
        if addressed not in (0, node_id):
            return
        if command in (0x81, 0x82):
            # python canopen's node takes a reset's state and leaves the rest to its
            # application, which this is: the boot-up message, then pre-operational (where
            # the heartbeat of 0x1017 starts).
            node.nmt.send_command(0x82)
            node.nmt.send_command(0x80)
        elif node.nmt._heartbeat_time_ms:
            # A fresh producer, so that the next heartbeat carries the new state.
            node.nmt.start_heartbeat(node.nmt._heartbeat_time_ms)
        say(event="nmt", data=bytes(data).hex(), state=node.nmt.state)

    network.subscribe(0, nmt)

    # Boot-up: pre-operational, announced by its boot-up message.
    node.nmt.state = "PRE-OPERATIONAL"
    network.send_message(0x700 + node_id, [0x00])
    say(event="ready")
    for line in sys.stdin:
        words = line.split()
        if not words:
            continue
        if words[0] == "heartbeat":
            node.nmt.start_heartbeat(int(words[1]))
        elif words[0] == "silence":
            node.nmt.stop_heartbeat()
        elif words[0] == "state":
            say(event="state", state=node.nmt.state)
        elif words[0] == "quit":
            break
    node.nmt.stop_heartbeat()
    network.disconnect()
    time.sleep(0.05)


if __name__ == "__main__":
    main()
