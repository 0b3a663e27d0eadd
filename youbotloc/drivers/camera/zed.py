"""ZED stereo camera facts and pure helpers: modes, side-by-side split, YUYV decoding, calibration.

A ZED (ZED, ZED-M, ZED 2, ZED 2i) is a UVC camera that sends both eyes in one side-by-side
(SBS) frame: the left eye is the left half. Over V4L2 it speaks raw YUYV (4:2:2, 2 bytes per
pixel); every eye width is even, so a frame can be split per row at byte ``eye_width * 2``
before any colour conversion and only the eye that is needed gets converted.

The calibration file ``SN<serial>.conf`` (from the ZED tools or
``calib.stereolabs.com/?SN=<serial>``) is an INI file with ``[LEFT_CAM_<res>]`` and
``[RIGHT_CAM_<res>]`` sections (fx, fy, cx, cy, k1, k2, p1, p2, k3 in pixels of that eye size)
and a ``[STEREO]`` section (``Baseline`` and ``TY_<res>``, ``TZ_<res>`` in millimetres,
``RX_<res>``, ``CV_<res>``, ``RZ_<res>`` a Rodrigues rotation in radians), where ``<res>`` is
``2K``, ``FHD``, ``HD`` or ``VGA``.

Everything here is pure (no device I/O): the driver in :mod:`youbotloc.drivers.camera.v4l2`
moves the bytes.
"""

from __future__ import annotations

import configparser
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from youbotloc.errors import ConfigError, ProtocolError
from youbotloc.types import parse_size as parse_wxh

#: USB vendor id of Stereolabs.
ZED_VENDOR_ID = 0x2B03
#: UVC product ids -> model name. The IMU/MCU HID functions (0xf681, 0xf781, 0xf881) are not
#: video devices and are not listed.
ZED_PRODUCTS: dict[int, str] = {
    0xF580: "ZED",
    0xF582: "ZED",
    0xF680: "ZED-M",
    0xF682: "ZED-M",
    0xF780: "ZED 2",
    0xF880: "ZED 2i",
}


@dataclass(frozen=True)
class ZedMode:
    """One ZED video mode: the size of one eye, the frame rates it runs at, its calibration key.

    Attributes:
        name: ``HD2K``, ``HD1080``, ``HD720`` or ``VGA``.
        eye_width: width of one eye in pixels (the SBS frame is twice as wide).
        eye_height: height in pixels.
        fps: the frame rates the camera offers in this mode.
        calib_key: the suffix of this mode's sections in ``SN<serial>.conf``.
    """

    name: str
    eye_width: int
    eye_height: int
    fps: tuple[int, ...]
    calib_key: str

    @property
    def width(self) -> int:
        """Width of the side-by-side frame the camera sends."""
        return 2 * self.eye_width

    @property
    def height(self) -> int:
        """Height of the side-by-side frame."""
        return self.eye_height

    @property
    def eye_size(self) -> tuple[int, int]:
        """``(width, height)`` of one eye."""
        return (self.eye_width, self.eye_height)

    @property
    def sbs_size(self) -> tuple[int, int]:
        """``(width, height)`` of the side-by-side frame."""
        return (self.width, self.height)

    def yuyv_bytes(self) -> int:
        """Bytes in one raw YUYV side-by-side frame."""
        return self.width * self.height * 2


MODES: dict[str, ZedMode] = {
    "HD2K": ZedMode("HD2K", 2208, 1242, (15,), "2K"),
    "HD1080": ZedMode("HD1080", 1920, 1080, (15, 30), "FHD"),
    "HD720": ZedMode("HD720", 1280, 720, (15, 30, 60), "HD"),
    "VGA": ZedMode("VGA", 672, 376, (15, 30, 60, 100), "VGA"),
}

_ALIASES = {"WVGA": "VGA", "2K": "HD2K", "FHD": "HD1080", "HD": "HD720", "1080P": "HD1080",
            "720P": "HD720"}

_CUSTOM_RE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


def mode_by_name(name: str) -> ZedMode:
    """The mode called ``name`` (case-insensitive; ``WVGA``, ``2K``, ``FHD``, ``HD`` accepted).

    Raises:
        ValueError: unknown name (the message lists the modes).
    """
    key = name.strip().upper()
    key = _ALIASES.get(key, key)
    if key not in MODES:
        raise ValueError(f"unknown ZED mode {name!r} (modes: {', '.join(MODES)})")
    return MODES[key]


def parse_size(text: str) -> tuple[int, int] | None:
    """``"1280x720"`` -> ``(1280, 720)``; ``None`` when ``text`` is not a size."""
    if not _CUSTOM_RE.match(text):
        return None
    return parse_wxh(text.replace(" ", ""), what="camera mode")


def mode_for_sbs_size(width: int, height: int) -> ZedMode | None:
    """The mode whose side-by-side frame is ``width`` x ``height``, or ``None``."""
    for mode in MODES.values():
        if mode.sbs_size == (width, height):
            return mode
    return None


def mode_for_eye_size(width: int, height: int) -> ZedMode | None:
    """The mode whose single eye is ``width`` x ``height``, or ``None``."""
    for mode in MODES.values():
        if mode.eye_size == (width, height):
            return mode
    return None


# --- fourcc -------------------------------------------------------------------------------------

def fourcc_code(text: str) -> int:
    """``"YUYV"`` -> the V4L2/OpenCV fourcc integer."""
    if len(text) != 4:
        raise ValueError(f"a fourcc has 4 characters, got {text!r}")
    return sum((ord(c) & 0xFF) << (8 * i) for i, c in enumerate(text))


def fourcc_text(code: float | int) -> str:
    """The fourcc integer (OpenCV returns it as a float) -> ``"YUYV"``; ``""`` for 0."""
    value = int(code) & 0xFFFFFFFF
    if value == 0:
        return ""
    chars = [chr((value >> (8 * i)) & 0xFF) for i in range(4)]
    return "".join(c if c.isprintable() else "?" for c in chars)


# --- frame layout and colour ----------------------------------------------------------------------

def split_sbs(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a side-by-side image into ``(left, right)`` views (no copy).

    Works on BGR ``(h, 2w, 3)`` and raw YUYV ``(h, 2w, 2)`` alike.

    Raises:
        ProtocolError: the width is odd, or (for YUYV) the halves would cut a macropixel.
    """
    if image.ndim < 2:
        raise ProtocolError(f"expected an image, got shape {image.shape}")
    w = image.shape[1]
    if w % 2:
        raise ProtocolError(f"side-by-side frame has an odd width {w}")
    half = w // 2
    if image.ndim == 3 and image.shape[2] == 2 and half % 2:
        raise ProtocolError(f"YUYV eye width {half} is odd: the split would cut a macropixel")
    return image[:, :half], image[:, half:]


def eye_view(image: np.ndarray, eye: str) -> np.ndarray:
    """One eye (``"left"`` or ``"right"``) of a side-by-side image, as a view."""
    left, right = split_sbs(image)
    if eye == "left":
        return left
    if eye == "right":
        return right
    raise ValueError(f"eye must be 'left' or 'right', got {eye!r}")


def yuyv_from_buffer(buf: np.ndarray, width: int, height: int) -> np.ndarray:
    """The raw V4L2 YUYV buffer (OpenCV gives ``1 x bytesused`` with ``CONVERT_RGB=0``) as an
    ``(height, width, 2)`` uint8 array (a view when possible).

    Raises:
        ProtocolError: the buffer does not hold exactly ``width * height * 2`` bytes.
    """
    expected = width * height * 2
    if buf.dtype != np.uint8:
        raise ProtocolError(f"YUYV buffer must be uint8, got {buf.dtype}")
    if buf.size != expected:
        raise ProtocolError(f"YUYV buffer has {buf.size} bytes, {width}x{height} needs "
                            f"{expected} (camera sent another size or a partial frame)")
    return buf.reshape(height, width, 2)


def yuyv_to_bgr(yuyv: np.ndarray) -> np.ndarray:
    """YUYV ``(h, w, 2)`` (a view into a wider frame is fine) -> BGR ``(h, w, 3)`` uint8."""
    if yuyv.ndim != 3 or yuyv.shape[2] != 2:
        raise ProtocolError(f"YUYV image must be (h, w, 2), got {yuyv.shape}")
    if yuyv.shape[1] % 2:
        raise ProtocolError(f"YUYV width {yuyv.shape[1]} is odd")
    return cv2.cvtColor(yuyv, cv2.COLOR_YUV2BGR_YUYV)


def bgr_to_yuyv(bgr: np.ndarray) -> np.ndarray:
    """BGR ``(h, w, 3)`` -> YUYV ``(h, w, 2)`` (for fakes and benchmarks; BT.601, studio range,
    the inverse of OpenCV's ``COLOR_YUV2BGR_YUYV``)."""
    h, w = bgr.shape[:2]
    if w % 2:
        raise ValueError(f"YUYV needs an even width, got {w}")
    yuv = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV).astype(np.float32)
    y = yuv[:, :, 0] * (219.0 / 255.0) + 16.0
    u = (yuv[:, :, 1] - 128.0) * (224.0 / 255.0) + 128.0
    v = (yuv[:, :, 2] - 128.0) * (224.0 / 255.0) + 128.0
    out = np.empty((h, w, 2), np.float32)
    out[:, :, 0] = y
    out[:, 0::2, 1] = (u[:, 0::2] + u[:, 1::2]) / 2.0
    out[:, 1::2, 1] = (v[:, 0::2] + v[:, 1::2]) / 2.0
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def decode_eyes(buf: np.ndarray, *, width: int, height: int, pixel_format: str, sbs: bool,
                eye: str, both: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Turn one buffer from OpenCV into ``(chosen eye BGR, right eye BGR or None)``.

    ``buf`` is what ``VideoCapture.read()`` gave: a raw ``1 x N`` YUYV buffer (``CONVERT_RGB=0``),
    a raw JPEG buffer, or a BGR image (the backend converted already). With ``sbs`` the frame is
    split and only the eyes asked for are converted; without it the whole frame is the image.
    ``both`` also returns the right eye (``None`` otherwise).

    Raises:
        ProtocolError: the buffer cannot be a ``width`` x ``height`` frame in that format.
    """
    if buf.ndim == 3 and buf.shape[2] == 3:
        bgr = buf
        if bgr.shape[:2] != (height, width):
            raise ProtocolError(f"frame is {bgr.shape[1]}x{bgr.shape[0]}, expected "
                                f"{width}x{height}")
        if not sbs:
            return bgr, None
        left, right = split_sbs(bgr)
        chosen = np.ascontiguousarray(left if eye == "left" else right)
        return chosen, (np.ascontiguousarray(right) if both else None)
    flat = buf.reshape(-1) if buf.ndim == 2 and buf.shape[0] == 1 else buf
    if pixel_format == "MJPG":
        decoded = cv2.imdecode(np.ascontiguousarray(flat).reshape(-1), cv2.IMREAD_COLOR)
        if decoded is None:
            raise ProtocolError("MJPG buffer is not a decodable JPEG (partial frame?)")
        return decode_eyes(decoded, width=width, height=height, pixel_format="BGR", sbs=sbs,
                           eye=eye, both=both)
    if pixel_format != "YUYV":
        raise ProtocolError(f"cannot decode raw {pixel_format!r} buffers")
    yuyv = yuyv_from_buffer(flat, width, height) if flat.ndim == 1 else flat
    if yuyv.shape != (height, width, 2):
        raise ProtocolError(f"YUYV frame has shape {yuyv.shape}, expected ({height}, {width}, 2)")
    if not sbs:
        return yuyv_to_bgr(yuyv), None
    left, right = split_sbs(yuyv)
    chosen = yuyv_to_bgr(left if eye == "left" else right)
    if not both:
        return chosen, None
    return chosen, (chosen if eye == "right" else yuyv_to_bgr(right))


# --- calibration ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics and Brown-Conrady distortion of one eye, in pixels of that eye."""

    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def distortion(self) -> np.ndarray:
        """OpenCV distortion vector ``(k1, k2, p1, p2, k3)``."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3], dtype=np.float64)


@dataclass(frozen=True)
class StereoCalibration:
    """Both eyes and their relative pose for one resolution.

    ``translation_m`` is ``(-Baseline, TY, TZ)`` converted to metres (the convention of
    Stereolabs' OpenCV sample); ``rotation_rodrigues`` is ``(RX, CV, RZ)`` in radians.
    """

    key: str
    left: Intrinsics
    right: Intrinsics
    translation_m: tuple[float, float, float]
    rotation_rodrigues: tuple[float, float, float]

    @property
    def baseline_m(self) -> float:
        """Distance between the eyes in metres."""
        return -self.translation_m[0]

    def rotation(self) -> np.ndarray:
        """The 3x3 rotation from the Rodrigues vector."""
        r, _ = cv2.Rodrigues(np.array(self.rotation_rodrigues, dtype=np.float64))
        return r


@dataclass(frozen=True)
class ZedCalibration:
    """A parsed ``SN<serial>.conf``: the stereo calibration of every resolution it holds."""

    source: str
    serial: str | None
    by_key: dict[str, StereoCalibration]

    def for_mode(self, mode: ZedMode) -> StereoCalibration:
        """The calibration of ``mode``.

        Raises:
            ConfigError: the file has no sections for this resolution.
        """
        if mode.calib_key not in self.by_key:
            have = ", ".join(sorted(self.by_key)) or "none"
            raise ConfigError(f"{self.source}: no [LEFT_CAM_{mode.calib_key}]/"
                              f"[RIGHT_CAM_{mode.calib_key}] calibration for mode {mode.name} "
                              f"(the file has: {have})")
        return self.by_key[mode.calib_key]


_SERIAL_RE = re.compile(r"^SN(\d+)\.conf$", re.IGNORECASE)
_CALIB_KEYS = ("2K", "FHD", "HD", "VGA")


def serial_from_filename(path: str | Path) -> str | None:
    """``.../SN12345.conf`` -> ``"12345"``; ``None`` for other names."""
    m = _SERIAL_RE.match(Path(path).name)
    return m.group(1) if m else None


def _num(section: configparser.SectionProxy, key: str, src: str, required: bool) -> float:
    if key not in section:
        if required:
            raise ConfigError(f"{src}: [{section.name}] has no {key!r}")
        return 0.0
    raw = section[key].strip()
    try:
        return float(raw)
    except ValueError as err:
        raise ConfigError(f"{src}: [{section.name}] {key} = {raw!r} is not a number") from err


def _intrinsics(section: configparser.SectionProxy, src: str) -> Intrinsics:
    req = {k: _num(section, k, src, True) for k in ("fx", "fy", "cx", "cy")}
    if req["fx"] <= 0 or req["fy"] <= 0:
        raise ConfigError(f"{src}: [{section.name}] focal lengths must be positive")
    opt = {k: _num(section, k, src, False) for k in ("k1", "k2", "p1", "p2", "k3")}
    return Intrinsics(**req, **opt)


def parse_calibration(text: str, name: str = "<calibration>",
                      serial: str | None = None) -> ZedCalibration:
    """Parse the text of a ZED ``SN<serial>.conf`` file.

    Args:
        text: the file's contents.
        name: where it came from, for messages (a file name gives the serial).
        serial: the serial number, if known; else taken from ``name``.

    Raises:
        ConfigError: not an INI file, a number that is not one, or no complete resolution.
    """
    parser = configparser.ConfigParser(interpolation=None, strict=False)
    try:
        parser.read_string(text, source=name)
    except configparser.Error as err:
        raise ConfigError(f"{name}: not a ZED calibration file: "
                          f"{str(err).splitlines()[0]}") from err
    sections = {s.upper(): parser[s] for s in parser.sections()}
    stereo = sections.get("STEREO")
    by_key: dict[str, StereoCalibration] = {}
    for key in _CALIB_KEYS:
        left = sections.get(f"LEFT_CAM_{key}")
        right = sections.get(f"RIGHT_CAM_{key}")
        if left is None or right is None:
            continue
        if stereo is None:
            raise ConfigError(f"{name}: has [LEFT_CAM_{key}] but no [STEREO] section")
        baseline_mm = _num(stereo, "Baseline", name, True)
        t = (-baseline_mm / 1000.0, _num(stereo, f"TY_{key}", name, False) / 1000.0,
             _num(stereo, f"TZ_{key}", name, False) / 1000.0)
        r = (_num(stereo, f"RX_{key}", name, False), _num(stereo, f"CV_{key}", name, False),
             _num(stereo, f"RZ_{key}", name, False))
        by_key[key] = StereoCalibration(key, _intrinsics(left, name), _intrinsics(right, name),
                                        t, r)
    if not by_key:
        raise ConfigError(f"{name}: no [LEFT_CAM_<res>] and [RIGHT_CAM_<res>] section pair "
                          f"(res one of {', '.join(_CALIB_KEYS)}): not a ZED calibration file")
    return ZedCalibration(source=name, serial=serial or serial_from_filename(name), by_key=by_key)


def find_calibration_file(path: str | Path, serial: str | None) -> Path:
    """The calibration file ``path`` names: the file itself, or ``SN<serial>.conf`` in a folder
    (the only ``SN*.conf`` there when the serial is not known).

    Raises:
        ConfigError: nothing suitable there.
    """
    p = Path(path).expanduser()
    if p.is_file():
        return p
    if not p.is_dir():
        raise ConfigError(f"calibration {p}: no such file or folder")
    if serial:
        candidates = [c for c in p.iterdir() if serial_from_filename(c) == str(serial)]
        if candidates:
            return candidates[0]
        raise ConfigError(f"calibration folder {p} has no SN{serial}.conf (download it from "
                          f"https://calib.stereolabs.com/?SN={serial})")
    found = sorted(c for c in p.iterdir() if serial_from_filename(c))
    if len(found) == 1:
        return found[0]
    if not found:
        raise ConfigError(f"calibration folder {p} has no SN<serial>.conf file")
    raise ConfigError(f"calibration folder {p} has several SN*.conf files and the camera's "
                      f"serial is unknown: name the file")


def load_calibration(path: str | Path, serial: str | None = None) -> ZedCalibration:
    """Read a calibration file (or find ``SN<serial>.conf`` in a folder) and parse it."""
    f = find_calibration_file(path, serial)
    try:
        text = f.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        raise ConfigError(f"calibration {f}: cannot read: {err}") from err
    return parse_calibration(text, str(f), serial)


@dataclass(frozen=True, eq=False)
class RectifyMaps:
    """Undistort-and-rectify maps for both eyes at one eye size, with the new projections.

    ``p_left`` / ``p_right`` are the 3x4 projection matrices of the rectified eyes (``P2[0, 3]``
    is ``-fx * baseline_m``).
    """

    size: tuple[int, int]
    left: tuple[np.ndarray, np.ndarray]
    right: tuple[np.ndarray, np.ndarray]
    p_left: np.ndarray
    p_right: np.ndarray

    def apply(self, image: np.ndarray, eye: str) -> np.ndarray:
        """Rectify one eye's image (``(h, w[, c])`` of :attr:`size`)."""
        if (image.shape[1], image.shape[0]) != self.size:
            raise ValueError(f"image is {image.shape[1]}x{image.shape[0]}, maps are for "
                             f"{self.size[0]}x{self.size[1]}")
        mx, my = self.left if eye == "left" else self.right
        return cv2.remap(image, mx, my, cv2.INTER_LINEAR)


def rectify_maps(calib: StereoCalibration, size: tuple[int, int]) -> RectifyMaps:
    """Rectification maps for ``calib`` at eye ``size`` (``(w, h)``), as Stereolabs' OpenCV
    sample computes them (``stereoRectify`` with ``CALIB_ZERO_DISPARITY``, ``alpha=0``)."""
    k1, d1 = calib.left.matrix(), calib.left.distortion()
    k2, d2 = calib.right.matrix(), calib.right.distortion()
    t = np.array(calib.translation_m, dtype=np.float64).reshape(3, 1)
    r1, r2, p1, p2, *_ = cv2.stereoRectify(k1, d1, k2, d2, size, calib.rotation(), t,
                                           flags=cv2.CALIB_ZERO_DISPARITY, alpha=0,
                                           newImageSize=size)
    left = cv2.initUndistortRectifyMap(k1, d1, r1, p1, size, cv2.CV_32FC1)
    right = cv2.initUndistortRectifyMap(k2, d2, r2, p2, size, cv2.CV_32FC1)
    return RectifyMaps(size=size, left=(left[0], left[1]), right=(right[0], right[1]),
                       p_left=p1, p_right=p2)
