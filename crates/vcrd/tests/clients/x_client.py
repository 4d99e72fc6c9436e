"""An independent X11 client for the window tests (python-xlib): grabs the screen as a person
would see it, and presses keys through the XTEST extension as a keyboard would.

  x_client.py grab OUT.png      the root window's pixels, as PNG
  x_client.py hold NAME...      as `key`, but holds the keys down (repeating, as a keyboard
                                does) until stdin closes
  x_client.py key NAME          gives the vcr window the focus (there is no window manager),
                                and presses and releases the key with that keysym name
                                (e.g. Escape) as a keyboard would
"""

import select
import sys
import zlib
import struct

from Xlib import X, XK, display
from Xlib.ext import xtest


def png(width, height, rgb):
    rows = b"".join(b"\x00" + rgb[y * width * 3:(y + 1) * width * 3] for y in range(height))

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")


def grab(out):
    d = display.Display()
    root = d.screen().root
    geo = root.get_geometry()
    image = root.get_image(0, 0, geo.width, geo.height, X.ZPixmap, 0xFFFFFFFF)
    data = image.data
    # 24-bit TrueColor in 32-bit pixels, little-endian BGRX.
    rgb = bytearray(geo.width * geo.height * 3)
    rgb[0::3] = data[2::4]
    rgb[1::3] = data[1::4]
    rgb[2::3] = data[0::4]
    with open(out, "wb") as f:
        f.write(png(geo.width, geo.height, bytes(rgb)))


def vcr_window(d):
    for w in d.screen().root.query_tree().children:
        name = w.get_wm_name() or ""
        if isinstance(name, bytes):
            name = name.decode("utf-8", "replace")
        if name.startswith("vcr"):
            return w
    sys.exit("no vcr window on the screen")


def keycode(d, name):
    code = d.keysym_to_keycode(XK.string_to_keysym(name))
    if code == 0:
        sys.exit("no keycode for " + name)
    return code


def hold(names):
    d = display.Display()
    vcr_window(d).set_input_focus(X.RevertToParent, X.CurrentTime)
    codes = [keycode(d, n) for n in names]
    for c in codes:
        xtest.fake_input(d, X.KeyPress, c)
    d.sync()
    print("held", flush=True)
    # Until stdin closes, press the keys again every 0.2 s, as a keyboard's autorepeat does.
    while not select.select([sys.stdin], [], [], 0.2)[0]:
        for c in codes:
            xtest.fake_input(d, X.KeyPress, c)
        d.sync()
    sys.stdin.read()
    for c in codes:
        xtest.fake_input(d, X.KeyRelease, c)
    d.sync()


def key(name):
    d = display.Display()
    screen = d.screen()
    # No window manager gives the window the focus: give it, as clicking into it would.
    w = vcr_window(d)
    w.set_input_focus(X.RevertToParent, X.CurrentTime)
    xtest.fake_input(d, X.MotionNotify, x=screen.width_in_pixels // 2, y=screen.height_in_pixels // 2)
    d.sync()
    code = d.keysym_to_keycode(XK.string_to_keysym(name))
    if code == 0:
        sys.exit("no keycode for " + name)
    xtest.fake_input(d, X.KeyPress, code)
    d.sync()
    xtest.fake_input(d, X.KeyRelease, code)
    d.sync()


if __name__ == "__main__":
    if sys.argv[1] == "grab":
        grab(sys.argv[2])
    elif sys.argv[1] == "key":
        key(sys.argv[2])
    elif sys.argv[1] == "hold":
        hold(sys.argv[2:])
    else:
        sys.exit("usage: x_client.py grab OUT.png | key NAME")
