"""The one reader of image files: the size from the header first, then a bounded decode.

Every frame, depth image and right eye that youbotloc reads from a file goes through here, so
an image is checked the same way by ``dataset import``, ``dataset build``, training, ``map
build`` and ``map localize``:

* the file is a regular file (:func:`youbotloc.files.open_regular`: a FIFO or a device is
  refused, never read);
* its width and height come from the format's header (PNG ``IHDR``, JPEG ``SOFn``, BMP, WebP,
  TIFF) before anything is decoded, and a side over :data:`youbotloc.types.MAX_IMAGE_SIDE` is
  refused (a 74-byte PNG can declare 60000 x 60000 pixels: 10 GB decoded);
* a cut-off file is refused (a JPEG without its end-of-image marker, a PNG without its
  ``IEND`` chunk, a BMP or WebP shorter than its header says): OpenCV decodes a truncated JPEG
  with a grey or smeared bottom and only a warning on stderr;
* the decoded image must have the size its header declared.

:func:`encode_image` is the one encoder (JPEG, PNG) of every image the package writes.

:func:`probe_image` reads only the header and the last bytes (for the size and the
truncation check of a whole folder of frames); :func:`read_image` decodes. Failures are
:class:`~youbotloc.errors.ImageError` with a ``reason`` to count them under.

Part of the core: imports nothing of the package but the errors, the file checks and the
size bound; OpenCV is imported when an image is decoded or encoded.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from youbotloc.errors import ImageError
from youbotloc.files import open_regular
from youbotloc.types import MAX_IMAGE_SIDE

#: how much of a file's start is searched for the size (a JPEG's EXIF block and thumbnail
#: come before its frame header; 64 KiB each at most, by the format)
HEAD_BYTES = 1 << 20
#: how much of a file's end is read: the end marker (after any zero padding) and a TIFF's
#: image directory when it follows the pixels
TAIL_BYTES = 1 << 16
#: the largest image file read: MAX_IMAGE_SIDE squared, 4 channels of 16 bits, uncompressed
MAX_IMAGE_BYTES = MAX_IMAGE_SIDE * MAX_IMAGE_SIDE * 8 + (1 << 20)
#: what ends a PNG: the IEND chunk (length 0, type, CRC)
PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic...): not DHT
#: (C4), JPG (C8) or DAC (CC)
_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})

Mode = Literal["color", "gray", "unchanged"]


@dataclass(frozen=True)
class ImageHeader:
    """What an image file's header says.

    Attributes:
        format: ``png``, ``jpeg``, ``bmp``, ``webp`` or ``tiff``.
        width, height: pixels.
        bit_depth: bits per sample (8 for ordinary frames, 16 for depth PNGs).
        channels: samples per pixel (1 grey, 3 colour, 4 with alpha; a palette PNG counts 3).
    """

    format: str
    width: int
    height: int
    bit_depth: int
    channels: int

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)``."""
        return self.width, self.height


def _png(head: bytes) -> tuple[int, int, int, int]:
    if len(head) < 33 or head[12:16] != b"IHDR":
        raise ValueError("no IHDR chunk")
    w, h, depth, colour = struct.unpack(">IIBB", head[16:26])
    channels = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}.get(colour)
    if channels is None:
        raise ValueError(f"colour type {colour}")
    return w, h, depth, channels


def _jpeg(head: bytes) -> tuple[int, int, int, int]:
    i = 2
    n = len(head)
    while i + 4 <= n:
        if head[i] != 0xFF:
            raise ValueError(f"no marker at byte {i}")
        m = head[i + 1]
        if m == 0xFF:  # fill byte
            i += 1
            continue
        if m in (0x01, 0xD8) or 0xD0 <= m <= 0xD7:  # markers without a length
            i += 2
            continue
        (length,) = struct.unpack(">H", head[i + 2:i + 4])
        if m in _SOF:
            if i + 10 > n:
                break
            depth, h, w, comps = struct.unpack(">BHHB", head[i + 4:i + 10])
            return w, h, depth, comps
        if m in (0xDA, 0xD9):  # scan data or the end before any frame header
            raise ValueError("no frame header before the scan")
        if length < 2:
            raise ValueError(f"segment length {length}")
        i += 2 + length
    raise ValueError(f"no frame header in the first {n} bytes")


def _bmp(head: bytes) -> tuple[int, int, int, int]:
    (dib,) = struct.unpack("<I", head[14:18])
    if dib == 12:
        w, h, _planes, bpp = struct.unpack("<HHHH", head[18:26])
    else:
        w, h, _planes, bpp = struct.unpack("<iiHH", head[18:30])
    return w, abs(h), 8, max(1, bpp // 8)


def _bmp_bytes(head: bytes, w: int, h: int) -> int | None:
    """The bytes an uncompressed BMP must have, else None (compressed: not checked)."""
    offset, dib = struct.unpack("<II", head[10:18])
    if dib == 12:
        bpp, compression = struct.unpack("<H", head[24:26])[0], 0
    else:
        bpp, compression = struct.unpack("<HI", head[28:34])
    if compression not in (0, 3, 6):
        return None
    return int(offset + ((bpp * w + 31) // 32) * 4 * h)


def _webp(head: bytes) -> tuple[int, int, int, int]:
    kind = head[12:16]
    if kind == b"VP8 ":
        if head[23:26] != b"\x9d\x01\x2a":
            raise ValueError("no VP8 start code")
        w, h = struct.unpack("<HH", head[26:30])
        return w & 0x3FFF, h & 0x3FFF, 8, 3
    if kind == b"VP8L":
        if head[20] != 0x2F:
            raise ValueError("no VP8L signature")
        (bits,) = struct.unpack("<I", head[21:25])
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1, 8, 4
    if kind == b"VP8X":
        w = int.from_bytes(head[24:27], "little") + 1
        h = int.from_bytes(head[27:30], "little") + 1
        return w, h, 8, 4
    raise ValueError(f"chunk {kind!r}")


def _tiff(head: bytes, tail: bytes = b"", size: int = 0) -> tuple[int, int, int, int]:
    def at(o: int, n: int) -> bytes:
        if o + n <= len(head):
            return head[o:o + n]
        t0 = size - len(tail)
        if o >= t0 and o + n <= size:  # writers often put the directory after the pixels
            return tail[o - t0:o - t0 + n]
        raise ValueError(f"image directory at byte {o} of {size}")

    e = "<" if head[:2] == b"II" else ">"
    (ifd,) = struct.unpack(e + "I", at(4, 4))
    (count,) = struct.unpack(e + "H", at(ifd, 2))
    tags: dict[int, int] = {}
    for k in range(count):
        o = ifd + 2 + 12 * k
        tag, typ, _n = struct.unpack(e + "HHI", at(o, 8))
        if typ == 3:  # SHORT
            (v,) = struct.unpack(e + "H", at(o + 8, 2))
        elif typ == 4:  # LONG
            (v,) = struct.unpack(e + "I", at(o + 8, 4))
        else:
            continue
        tags[tag] = v
    if 256 not in tags or 257 not in tags:
        raise ValueError("no ImageWidth/ImageLength")
    depth = tags.get(258, 8) if tags.get(277, 1) == 1 else 8
    return tags[256], tags[257], depth, tags.get(277, 1)


def _kind(head: bytes) -> str | None:
    if head.startswith(PNG_SIGNATURE):
        return "png"
    if head[:2] == b"\xff\xd8":
        return "jpeg"
    if head[:2] == b"BM" and len(head) >= 30:
        return "bmp"
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "webp"
    if head[:4] in (b"II*\x00", b"MM\x00*"):
        return "tiff"
    return None


_PARSERS = {"png": _png, "jpeg": _jpeg, "bmp": _bmp, "webp": _webp}


def parse_header(head: bytes, tail: bytes, size: int, name: str = "image", *,
                 max_side: int = MAX_IMAGE_SIDE) -> ImageHeader:
    """The header of an image from its first bytes (``head``, up to :data:`HEAD_BYTES`), its
    last bytes (``tail``, up to :data:`TAIL_BYTES`) and its length in bytes; pure, no I/O.

    Raises:
        ImageError: ``unreadable_image`` (not one of the formats, or a malformed header),
            ``image_too_large`` (a side over ``max_side``) or ``truncated_image``.
    """
    kind = _kind(head)
    if kind is None:
        raise ImageError("unreadable_image", f"{name}: not an image (PNG, JPEG, BMP, WebP or "
                                             "TIFF) by its first bytes")
    try:
        w, h, depth, channels = (_tiff(head, tail, size) if kind == "tiff"
                                 else _PARSERS[kind](head))
    except (ValueError, struct.error, IndexError) as err:
        if size <= len(head) and (kind in ("jpeg", "tiff") or not isinstance(err, ValueError)):
            raise ImageError("truncated_image", f"{name}: truncated {kind.upper()} (ends "
                                                f"before its header does)") from err
        raise ImageError("unreadable_image", f"{name}: malformed {kind.upper()} header "
                                             f"({err})") from err
    if w < 1 or h < 1:
        raise ImageError("unreadable_image", f"{name}: {kind.upper()} header declares "
                                             f"{w}x{h} pixels")
    if w > max_side or h > max_side:
        raise ImageError("image_too_large", f"{name}: {kind.upper()} header declares {w}x{h} "
                                            f"pixels; the largest side taken is {max_side}")
    if kind == "png" and not tail.endswith(PNG_END):
        raise ImageError("truncated_image", f"{name}: truncated PNG (no IEND chunk at the end)")
    if kind == "jpeg" and tail.rstrip(b"\0")[-2:] != b"\xff\xd9":
        raise ImageError("truncated_image", f"{name}: truncated JPEG (no end-of-image marker)")
    if kind == "bmp":
        need = _bmp_bytes(head, w, h)
        if need is not None and size < need:
            raise ImageError("truncated_image", f"{name}: truncated BMP ({size} of {need} "
                                                "bytes)")
    if kind == "webp":
        (riff,) = struct.unpack("<I", head[4:8])
        if size < riff + 8:
            raise ImageError("truncated_image", f"{name}: truncated WebP ({size} of "
                                                f"{riff + 8} bytes)")
    return ImageHeader(kind, int(w), int(h), int(depth), int(channels))


def _unreadable(message: str) -> ImageError:
    return ImageError("unreadable_image", message)


def probe_image(path: str | Path, *, max_side: int = MAX_IMAGE_SIDE) -> ImageHeader:
    """The header of an image file, read without decoding it: its first bytes for the size
    and its last bytes for the truncation check (see :func:`parse_header`)."""
    p = Path(path)
    try:
        with open_regular(p, what="image", max_bytes=MAX_IMAGE_BYTES,
                          error=_unreadable) as f:
            size = os.fstat(f.fileno()).st_size
            head = f.read(HEAD_BYTES)
            if size > len(head):
                f.seek(max(size - TAIL_BYTES, len(head)))
                tail = f.read()
            else:
                tail = head
    except FileNotFoundError as err:
        raise ImageError("unreadable_image", f"{p}: missing image") from err
    except OSError as err:
        raise ImageError("unreadable_image", f"{p}: cannot read the image: "
                                             f"{err.strerror or err}") from err
    return parse_header(head, tail, size, str(p), max_side=max_side)


_FLAGS = {"color": 1, "gray": 0, "unchanged": -1}  # cv2.IMREAD_COLOR, _GRAYSCALE, _UNCHANGED


def decode_image(data: bytes, name: str = "image", mode: Mode = "color", *,
                 max_side: int = MAX_IMAGE_SIDE) -> Any:
    """Decode image bytes after the header checks of :func:`parse_header`; the pixels as a
    numpy array (BGR for ``color``, 2-D for ``gray``, as stored for ``unchanged``)."""
    import cv2
    import numpy as np

    hdr = parse_header(data[:HEAD_BYTES], data[-TAIL_BYTES:], len(data), name, max_side=max_side)
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), _FLAGS[mode])
    except cv2.error as err:
        raise ImageError("unreadable_image", f"{name}: cannot decode the "
                                             f"{hdr.format.upper()}: "
                                             f"{str(err).strip().splitlines()[-1]}") from err
    if img is None:
        raise ImageError("unreadable_image", f"{name}: cannot decode the {hdr.format.upper()}")
    if (img.shape[1], img.shape[0]) != hdr.size:
        raise ImageError("unreadable_image", f"{name}: decoded {img.shape[1]}x{img.shape[0]}, "
                                             f"the header says {hdr.width}x{hdr.height}")
    return img


def read_image(path: str | Path, mode: Mode = "color", *,
               max_side: int = MAX_IMAGE_SIDE) -> Any:
    """Read and decode an image file with every check of this module (see :func:`decode_image`).

    Raises:
        ImageError: missing, not a regular file, not an image, truncated, too large, or not
            decodable; one line naming the file.
    """
    p = Path(path)
    try:
        with open_regular(p, what="image", max_bytes=MAX_IMAGE_BYTES,
                          error=_unreadable) as f:
            data = f.read()
    except FileNotFoundError as err:
        raise ImageError("unreadable_image", f"{p}: missing image") from err
    except OSError as err:
        raise ImageError("unreadable_image", f"{p}: cannot read the image: "
                                             f"{err.strerror or err}") from err
    return decode_image(data, str(p), mode, max_side=max_side)


# -- writing ----------------------------------------------------------------------------------

#: the formats :func:`encode_image` writes
EncodeFormat = Literal["jpeg", "png"]


def scale_image(image: Any, *, scale: float = 1.0, max_width: int = 0) -> tuple[Any, float]:
    """The image resized by ``scale``, then scaled down to at most ``max_width`` pixels wide
    (0: no limit), with area interpolation; returns it and the overall scale (to carry pixel
    coordinates onto it). An image that needs neither is returned as it is."""
    import cv2
    import numpy as np

    img = np.asarray(image)
    h, w = img.shape[:2]
    s = float(scale)
    if max_width and w * s > max_width:
        s = max_width / w
    if s == 1.0:
        return img, 1.0
    size = (max(1, round(w * s)), max(1, round(h * s)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA), s


def encode_image(image: Any, image_format: EncodeFormat | str = "jpeg", quality: int = 90,
                 scale: float = 1.0, *, max_width: int = 0) -> bytes:
    """The one image encoder: a BGR (or grey) image as JPEG (``quality`` 1..100) or PNG
    (fast compression, lossless) bytes, resized first by :func:`scale_image`.

    Raises:
        ImageError: ``unencodable_image``: an unknown format, or OpenCV cannot encode it.
    """
    import cv2
    import numpy as np

    if image_format not in ("jpeg", "png"):
        raise ImageError("unencodable_image", f"cannot encode images as {image_format!r} "
                                              "(jpeg, png)")
    img, _ = scale_image(image, scale=scale, max_width=max_width)
    img = np.ascontiguousarray(img)
    if image_format == "png":
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ImageError("unencodable_image", f"could not encode a {img.shape} image as "
                                              f"{image_format}")
    return bytes(buf.tobytes())
