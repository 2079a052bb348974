"""The one thing about PNG files that both ends need without decoding one: the header.

The client reads an image's size from it to describe a depth PNG it sends; the server
checks the size against its limit before any pixel is inflated.
"""

from __future__ import annotations

import struct

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def png_header(data: bytes) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from a PNG file's IHDR chunk; ValueError
    when `data` does not start like a PNG file."""
    if data[:8] != PNG_MAGIC or len(data) < 33 or data[12:16] != b"IHDR":
        raise ValueError("not a PNG file")
    width, height, depth, colour = struct.unpack(">IIBB", data[16:26])
    return width, height, depth, colour
