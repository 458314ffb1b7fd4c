"""A screenshot's size and colours, read from its PNG with the standard library alone (the
viewer's check in scripts/test.sh runs it before any venv exists; the certificate's browser test
imports it).

    python3 tests/python/png_check.py SHOT.png MIN_WIDTH MIN_HEIGHT MIN_COLOURS
"""

import struct
import sys
import zlib


def png_colours(png, step=7):
    """(width, height) and the distinct RGB triples of every `step`-th byte of the
    decompressed scanlines of an 8-bit RGB(A) PNG: enough to tell a drawn window from a blank."""
    assert png[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    pos, idat, size = 8, b"", None
    while pos < len(png):
        n, kind = struct.unpack(">I4s", png[pos:pos + 8])
        body = png[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            size = struct.unpack(">II", body[:8])
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    w, h = size
    pixels = zlib.decompress(idat)
    return (w, h), {pixels[i:i + 3] for i in range(1, min(len(pixels), 3 * w * h), step)}


if __name__ == "__main__":
    path, min_w, min_h, min_colours = sys.argv[1], *map(int, sys.argv[2:5])
    data = open(path, "rb").read()
    (w, h), colours = png_colours(data)
    assert w >= min_w and h >= min_h, f"screenshot is {w}x{h}"
    assert len(colours) > min_colours, f"only {len(colours)} colours: an empty window?"
    print(f"screenshot {w}x{h}, {len(data)} bytes, {len(colours)}+ colours")
