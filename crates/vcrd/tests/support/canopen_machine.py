"""The machine's bus as an independent implementation: its five valve drives and five encoders
as python `canopen` nodes (LocalNode, from the committed EDS files) on python-can's slcan
interface, for `vcrd onboard` to boot and drive. python canopen does NMT, the SDO server, the
heartbeat producer and the PDOs, configured from what the master wrote (`rpdo.read()` and
`tpdo.read()` on start); this script is the devices' application: a CiA 408 state machine of
its own on each drive, and a plant as plain as can be (each stroke moves at its spool times
its full speed) behind the encoders. python canopen has no heartbeat consumer for a local node,
so the drives' consumer is this script's own code, from the 0x1016:1 the master wrote (CiA
301: watched from the producer's first heartbeat): a master silent past the consumer time puts
the drive in FAULT_HOLD, spool closed, with an EMCY 0x8130; only the fault-reset bit's rising
edge leaves it.

argv: channel, EDS folder, the bus as JSON. Prints one JSON line per event (ready, a drive's
state change) and, on the stdin command `report`, the drives' setpoints and the strokes;
`silence NODE` cuts a node off the bus (no heartbeat, no PDOs) as a broken cable would."""

import json
import sys
import threading
import time

import canopen
from canopen_bus import connect

FULL = 16384
STATES = {0b1001: "DISABLED", 0b1011: "HOLD", 0b1111: "ACTIVE"}
FAULT_HOLD = 0b0011
RESET = 0b1000


def say(**event):
    print(json.dumps(event), flush=True)


def drive_state(word):
    """CiA 408's demanded state from the control word's D, H, M bits (no faults here)."""
    if word & 0b001 == 0:
        return 0b1000, "INIT"
    if word & 0b010 == 0:
        return 0b1001, "DISABLED"
    if word & 0b100 == 0:
        return 0b1011, "HOLD"
    return 0b1111, "ACTIVE"


def mapped(pdo_map, index, sub):
    for var in pdo_map.map:
        if var.index == index and var.subindex == sub:
            return var
    raise KeyError(f"{index:#06x}:{sub} is not mapped in {pdo_map.name}")


class Machine:
    def __init__(self, network, eds, bus):
        self.lock = threading.Lock()
        self.bus = bus
        self.nodes = {}
        self.started = set()
        self.cut = set()
        self.strokes = list(bus["strokes_m"])
        self.swing = bus["swing_rad"]
        self.spools = {n: 0.0 for n in bus["valves"]}
        self.setpoints = {n: 0 for n in bus["valves"]}
        self.states = {n: "DISABLED" for n in bus["valves"]}
        self.last_sync = None
        self.words = {n: 0 for n in bus["valves"]}
        # Each producer's last heartbeat, by node id, on this script's clock.
        self.heard = {}
        kinds = [(n, "vcr_valve_drive.eds") for n in bus["valves"]]
        kinds += [(n, "vcr_linear_encoder.eds") for n in bus["linear"]]
        kinds += [(bus["rotary"], "vcr_rotary_encoder.eds")]
        for node_id, file in kinds:
            node = canopen.LocalNode(node_id, f"{eds}/{file}")
            network.add_node(node)
            self.nodes[node_id] = node
        network.subscribe(0, self.on_nmt)
        network.subscribe(0x80, self.on_sync)
        for producer in range(1, 128):
            network.subscribe(0x700 + producer, self.on_heartbeat)
        self.network = network
        self.stopping = threading.Event()
        threading.Thread(target=self.consume, daemon=True).start()

    def on_heartbeat(self, can_id, data, timestamp):
        with self.lock:
            self.heard[can_id - 0x700] = time.monotonic()

    def consume(self):
        """The drives' heartbeat consumers, checked every 2 ms."""
        while not self.stopping.wait(0.002):
            with self.lock:
                now = time.monotonic()
                for node_id in self.spools:
                    if node_id in self.cut or self.states[node_id] == "FAULT_HOLD":
                        continue
                    entry = self.nodes[node_id].sdo[0x1016][1].raw
                    producer, time_ms = (entry >> 16) & 0xFF, entry & 0xFFFF
                    last = self.heard.get(producer)
                    if producer == 0 or time_ms == 0 or last is None:
                        continue
                    if now - last > time_ms / 1000:
                        self.fault(node_id, producer, (now - last) * 1000, time_ms)

    def fault(self, node_id, producer, after_ms, time_ms):
        self.states[node_id] = "FAULT_HOLD"
        self.spools[node_id] = 0.0
        self.network.send_message(0x80 + node_id, [0x30, 0x81, 0x11, producer, 0, 0, 0, 0])
        say(event="drive", node=node_id, state="FAULT_HOLD", after_ms=after_ms, consumer_ms=time_ms)

    def on_nmt(self, can_id, data, timestamp):
        command, addressed = data[0], data[1]
        for node_id, node in self.nodes.items():
            if addressed not in (0, node_id) or node_id in self.cut:
                continue
            if command in (0x81, 0x82):
                # python canopen leaves the reset's boot-up to its application.
                node.nmt.send_command(0x82)
                node.nmt.send_command(0x80)
                self.started.discard(node_id)
            elif command == 0x01 and node_id not in self.started:
                # Operational: the PDOs as the master configured them.
                if node_id in self.spools:
                    node.rpdo.read()
                node.tpdo.read()
                self.started.add(node_id)
            if node.nmt._heartbeat_time_ms:
                node.nmt.start_heartbeat(node.nmt._heartbeat_time_ms)

    def on_sync(self, can_id, data, timestamp):
        if len(data) != 0:
            return
        with self.lock:
            dt = 0.0 if self.last_sync is None else timestamp - self.last_sync
            self.last_sync = timestamp
            self.move(dt)
            for node_id in sorted(self.started - self.cut):
                node = self.nodes[node_id]
                if node_id in self.spools:
                    self.drive(node_id, node)
                self.sense(node_id, node)
                node.tpdo[1].transmit()

    def drive(self, node_id, node):
        rpdo = node.rpdo[1]
        word = mapped(rpdo, 0x6040, 0).raw if rpdo.is_received else 0
        setpoint = mapped(rpdo, 0x6300, 1).raw if rpdo.is_received else 0
        rising_reset = word & RESET and not self.words[node_id] & RESET
        self.words[node_id] = word
        status, name = drive_state(word)
        if self.states[node_id] == "FAULT_HOLD":
            if not rising_reset:
                tpdo = node.tpdo[1]
                mapped(tpdo, 0x6041, 0).raw = FAULT_HOLD
                mapped(tpdo, 0x6301, 1).raw = 0
                return
            status, name = 0b1011, "HOLD"
        if name != self.states[node_id]:
            self.states[node_id] = name
            say(event="drive", node=node_id, state=name)
        self.setpoints[node_id] = setpoint
        self.spools[node_id] = setpoint / FULL if name == "ACTIVE" else 0.0
        tpdo = node.tpdo[1]
        mapped(tpdo, 0x6041, 0).raw = status
        mapped(tpdo, 0x6301, 1).raw = round(self.spools[node_id] * FULL)

    def move(self, dt):
        b = self.bus
        for k, n in enumerate(b["valves"][:4]):
            self.strokes[k] += self.spools[n] * b["full_speed_m_s"][k] * dt
        self.swing += self.spools[b["valves"][4]] * b["swing_full_rad_s"] * dt

    def sense(self, node_id, node):
        b = self.bus
        tpdo = node.tpdo[1]
        if node_id in b["linear"]:
            k = b["linear"].index(node_id)
            speed = self.spools[b["valves"][k]] * b["full_speed_m_s"][k]
            mapped(tpdo, 0x6020, 1).raw = round(self.strokes[k] / b["stroke_step_m"])
            mapped(tpdo, 0x6030, 1).raw = round(speed / b["stroke_speed_step_m_s"])
        elif node_id == b["rotary"]:
            counts = round(self.swing / (2 * 3.141592653589793) * b["swing_counts_per_rev"])
            rate = self.spools[b["valves"][4]] * b["swing_full_rad_s"]
            mapped(tpdo, 0x6004, 0).raw = counts & 0xFFFFFFFF
            mapped(tpdo, 0x6030, 1).raw = round(rate / b["swing_speed_step_rad_s"])

    def silence(self, node_id):
        with self.lock:
            self.cut.add(node_id)
            self.nodes[node_id].nmt.stop_heartbeat()

    def report(self):
        with self.lock:
            say(
                event="report",
                setpoints={str(n): v for n, v in self.setpoints.items()},
                states={str(n): v for n, v in self.states.items()},
                spools={str(n): v for n, v in self.spools.items()},
                strokes_m=self.strokes,
            )


def main():
    channel, eds, bus = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
    network = connect(channel)
    machine = Machine(network, eds, bus)
    for node in machine.nodes.values():
        # Powered on: boot-up, pre-operational.
        node.nmt.state = "PRE-OPERATIONAL"
        network.send_message(0x700 + node.id, [0x00])
    say(event="ready")
    for line in sys.stdin:
        words = line.split()
        if words and words[0] == "report":
            machine.report()
        elif words and words[0] == "silence":
            machine.silence(int(words[1]))
            say(event="silenced", node=int(words[1]))
        elif words and words[0] == "quit":
            break
    machine.stopping.set()
    for node in machine.nodes.values():
        node.nmt.stop_heartbeat()
    network.disconnect()
    time.sleep(0.05)


if __name__ == "__main__":
    main()
