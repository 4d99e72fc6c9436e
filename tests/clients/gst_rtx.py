#!/usr/bin/env python3
"""GStreamer as the independent end of a camera's retransmissions (RFC 4588), in two roles.

receive SDP FEEDBACK_PORT FRAMES OUT DROP
    Receives the camera an SDP describes (its port, H.264 and rtx payload types read from the
    SDP's lines here) through `netsim` dropping DROP of its packets, into `rtpbin` in the AVPF
    profile with `do-retransmission` (its jitter buffer asks for what is lost, and its session
    sends the RTCP NACKs to 127.0.0.1:FEEDBACK_PORT) and `rtprtxreceive` as its auxiliary
    receiver, which takes the RTX packets back to the media they carry. Writes the first
    FRAMES decoded pictures as raw RGB to OUT, then prints one JSON line of the counters.

send HOST PORT SECONDS DROP
    A camera: `videotestsrc` encoded as H.264, `rtpbin` with `rtprtxsend` as its auxiliary
    sender (payload type 97 for 96, SSRC-multiplexed), `netsim` dropping DROP of what leaves
    it, to HOST:PORT, taking the receiver's RTCP on the socket it sends from. Prints its SDP
    (one JSON line: {"sdp": ...}), starts on a line on its standard input, and after SECONDS
    prints one JSON line of the counters.
"""

import json
import sys

import gi

gi.require_version("Gst", "1.0")
from gi.repository import GLib, Gst  # noqa: E402

MEDIA_PT, RTX_PT = 96, 97


def sdp_line(sdp, prefix):
    for line in sdp.splitlines():
        if line.startswith(prefix):
            return line[len(prefix):].strip()
    raise SystemExit(f"no {prefix} line in the SDP")


def rtx_payload_type(sdp, media_pt):
    """The rtx payload type whose apt is the media's, as the SDP states it."""
    for line in sdp.splitlines():
        if line.startswith("a=fmtp:") and f"apt={media_pt}" in line:
            return int(line[len("a=fmtp:"):].split()[0])
    raise SystemExit("the SDP offers no retransmissions")


def aux(element, media_pt, rtx_pt, found):
    """A handler of rtpbin's request-aux-sender or -receiver signal: a bin for session 0 around
    `element` (rtprtxsend or rtprtxreceive) mapping `media_pt` to `rtx_pt`, the element kept
    as found["rtx"] to read its counters."""

    def on_aux(_bin, _session):
        e = Gst.ElementFactory.make(element)
        pt_map = f"application/x-rtp-pt-map, {media_pt}=(uint){rtx_pt}"
        e.set_property("payload-type-map", Gst.Structure.new_from_string(pt_map))
        b = Gst.Bin.new(None)
        b.add(e)
        b.add_pad(Gst.GhostPad.new("sink_0", e.get_static_pad("sink")))
        b.add_pad(Gst.GhostPad.new("src_0", e.get_static_pad("src")))
        found["rtx"] = e
        return b

    return on_aux


def run(pipeline, until):
    """Plays `pipeline` until its end of stream, an error, or `until` seconds."""
    loop = GLib.MainLoop()
    failed = []

    def on_message(_bus, m):
        if m.type == Gst.MessageType.EOS:
            loop.quit()
        elif m.type == Gst.MessageType.ERROR:
            failed.append(str(m.parse_error()[0]))
            loop.quit()

    bus = pipeline.get_bus()
    bus.add_signal_watch()
    bus.connect("message", on_message)
    GLib.timeout_add_seconds(until, loop.quit)
    pipeline.set_state(Gst.State.PLAYING)
    loop.run()
    return failed


def receive(sdp_path, feedback_port, frames, out, drop):
    sdp = open(sdp_path).read()
    port = int(sdp_line(sdp, "m=video ").split()[0])
    media_pt = int(sdp_line(sdp, "m=video ").split()[2])
    rtx_pt = rtx_payload_type(sdp, media_pt)
    media_ssrc = int(sdp_line(sdp, "a=ssrc:").split()[0])
    # rtpbin's pads are linked only once its signals are connected: it asks for its
    # auxiliary receiver as the session is made.
    p = Gst.parse_launch(
        f"udpsrc port={port} address=127.0.0.1 "
        f"caps=application/x-rtp,media=video,clock-rate=90000,encoding-name=H264,payload={media_pt} "
        f"! netsim name=net drop-probability={drop} "
        "rtpbin name=rtpbin rtp-profile=avpf do-retransmission=true latency=300 "
        f"udpsink name=feedback host=127.0.0.1 port={feedback_port} sync=false async=false "
        "rtph264depay name=depay request-keyframe=true ! avdec_h264 ! videoconvert ! video/x-raw,format=RGB "
        f"! identity eos-after={frames + 1} ! filesink location={out}"
    )
    rtpbin = p.get_by_name("rtpbin")
    receiver = {}

    def on_pt_map(_bin, _session, pt):
        # The SDP's two payload types; anything else (vcr's repairs, which the SDP does not
        # name) is passed over.
        if pt == rtx_pt:
            return Gst.Caps.from_string(
                f"application/x-rtp,media=video,clock-rate=90000,encoding-name=RTX,apt={media_pt}"
            )
        if pt == media_pt:
            return Gst.Caps.from_string(
                f"application/x-rtp,media=video,clock-rate=90000,encoding-name=H264,payload={pt}"
            )
        return None

    def on_jitterbuffer(_bin, jb, _session, ssrc):
        if ssrc != media_ssrc:
            return
        # Without sender reports the jitter buffer knows no round trip and, by default, asks
        # again every fraction of a millisecond: a retry after 60 ms, as a LAN's round trip
        # and the camera's send cycle allow.
        jb.set_property("rtx-retry-timeout", 60)
        jb.set_property("rtx-min-retry-timeout", 60)
        receiver["jb"] = jb

    def on_pad(_bin, pad):
        sink = p.get_by_name("depay").get_static_pad("sink")
        name = pad.get_name()
        if name.startswith("recv_rtp_src_0_") and name.endswith(f"_{media_pt}") and not sink.is_linked():
            pad.link(sink)
        elif name.startswith("recv_rtp_src_"):
            # Anything else (a stream rtprtxreceive could not place) is passed over.
            fake = Gst.ElementFactory.make("fakesink")
            fake.set_property("async", False)
            p.add(fake)
            fake.sync_state_with_parent()
            pad.link(fake.get_static_pad("sink"))

    rtpbin.connect("request-aux-receiver", aux("rtprtxreceive", media_pt, rtx_pt, receiver))
    rtpbin.connect("request-pt-map", on_pt_map)
    rtpbin.connect("new-jitterbuffer", on_jitterbuffer)
    rtpbin.connect("pad-added", on_pad)
    p.get_by_name("net").link_pads("src", rtpbin, "recv_rtp_sink_0")
    # One receiver of one sender: RFC 4585's immediate feedback mode, each NACK sent at once
    # rather than with the next regular report.
    rtpbin.emit("get-internal-session", 0).set_property("rtcp-immediate-feedback-threshold", 2)
    rtpbin.link_pads("send_rtcp_src_0", p.get_by_name("feedback"), "sink")
    failed = run(p, 60)
    counts = {"errors": failed}
    if "rtx" in receiver:
        for k in ("num-rtx-requests", "num-rtx-packets", "num-rtx-assoc-packets"):
            counts[k] = receiver["rtx"].get_property(k)
    if "jb" in receiver:
        stats = receiver["jb"].get_property("stats")
        for k in ("num-pushed", "num-lost", "rtx-count", "rtx-success-count", "rtx-rtt"):
            ok, v = stats.get_uint64(k)
            counts[k] = v if ok else None
    p.set_state(Gst.State.NULL)
    print(json.dumps(counts), flush=True)


def send(host, port, seconds, drop):
    # The socket the camera sends from is the one its receiver's RTCP comes back to: the
    # sink sends from the source's socket.
    p = Gst.parse_launch(
        "videotestsrc is-live=true pattern=ball ! video/x-raw,width=320,height=240,framerate=15/1 "
        "! videoconvert ! openh264enc bitrate=400000 gop-size=150 ! h264parse config-interval=-1 "
        f"! rtph264pay name=pay pt={MEDIA_PT} mtu=1200 "
        "rtpbin name=rtpbin rtp-profile=avpf "
        f"netsim name=net drop-probability={drop} ! udpsink name=out host={host} port={port} "
        "sync=false close-socket=false "
        "udpsrc name=rtcp port=0 address=127.0.0.1 caps=application/x-rtcp"
    )
    rtpbin = p.get_by_name("rtpbin")
    sender = {}
    rtpbin.connect("request-aux-sender", aux("rtprtxsend", MEDIA_PT, RTX_PT, sender))
    p.get_by_name("pay").link_pads("src", rtpbin, "send_rtp_sink_0")
    rtpbin.link_pads("send_rtp_src_0", p.get_by_name("net"), "sink")
    p.get_by_name("rtcp").link_pads("src", rtpbin, "recv_rtcp_sink_0")
    # The source opens its socket going to READY; the sink takes it before it opens its own.
    rtcp = p.get_by_name("rtcp")
    rtcp.set_state(Gst.State.READY)
    p.get_by_name("out").set_property("socket", rtcp.get_property("used-socket"))
    p.set_state(Gst.State.PAUSED)
    sdp = (
        f"v=0\r\no=- 0 0 IN IP4 {host}\r\ns=gstreamer camera\r\nc=IN IP4 {host}\r\nt=0 0\r\n"
        f"m=video {port} RTP/AVP {MEDIA_PT} {RTX_PT}\r\na=rtpmap:{MEDIA_PT} H264/90000\r\n"
        f"a=fmtp:{MEDIA_PT} packetization-mode=1\r\na=rtpmap:{RTX_PT} rtx/90000\r\n"
        f"a=fmtp:{RTX_PT} apt={MEDIA_PT}\r\na=rtcp-fb:{MEDIA_PT} nack\r\na=recvonly\r\n"
    )
    print(json.dumps({"sdp": sdp}), flush=True)
    sys.stdin.readline()
    failed = run(p, int(seconds))
    e = sender.get("rtx")
    counts = {"errors": failed}
    if e is not None:
        for k in ("num-rtx-requests", "num-rtx-packets"):
            counts[k] = e.get_property(k)
    p.set_state(Gst.State.NULL)
    print(json.dumps(counts), flush=True)


if __name__ == "__main__":
    Gst.init(None)
    if sys.argv[1] == "receive":
        receive(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5], float(sys.argv[6]))
    elif sys.argv[1] == "send":
        send(sys.argv[2], int(sys.argv[3]), sys.argv[4], float(sys.argv[5]))
    else:
        raise SystemExit(__doc__)
