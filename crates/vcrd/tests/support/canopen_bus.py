"""The python `canopen` network of the CANopen tests' independent ends: python-can's slcan
interface on a pseudo-terminal, at 500 kbit/s."""

import canopen


def connect(channel):
    network = canopen.Network()
    network.connect(
        interface="slcan", channel=channel, bitrate=500000, ttyBaudrate=115200, sleep_after_open=0
    )
    return network
