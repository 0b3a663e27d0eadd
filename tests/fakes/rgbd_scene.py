"""A generated RGB-D sequence that is not clean: a hand-held Kinect-type sensor in a textured room.

The scene is the simulator's (:func:`youbotloc.sim.scene.build_scene`, drawn by
:class:`youbotloc.sim.render.Renderer`): a 6.5 x 4 x 2.6 m room with textured walls, floor and
ceiling and a few cabinets, crates and a locker, so that views have depth discontinuities. The
camera is carried by hand (:class:`HandHeldPath`): it walks loops around the room's middle, its
heading sweeps, it pitches and rolls, and each loop passes the same places again, a little off.

What the sensor does wrong (:class:`SensorModel`, every trait with a realistic default and a way
to switch it off; :meth:`SensorModel.clean` switches all off):

* depth noise with ``sigma_z = depth_noise * z**2`` (Kinect: 1.4e-3 / m), quantised to the
  PNG's 0.2 mm steps; no depth nearer than ``depth_min_m`` or beyond ``depth_max_m``; holes
  ``edge_hole_px`` wide around depth discontinuities, and a share of random dropouts;
* depth not registered to colour: the depth image is a pinhole image (the colour camera's
  ``fx fy cx cy``, no distortion) taken by a depth camera at ``T_color_depth`` from the colour
  camera, ``depth_offset_s`` +- ``depth_jitter_s`` after the colour frame (the streams are not
  synchronised; ``depth.txt`` has the true time), plus an unmodelled shift of
  ``residual_shift_px`` (the depth image moved by that many pixels);
* OpenCV radial-tangential distortion ``(k1, k2, p1, p2, k3)`` of the colour image (TUM fr1's
  by default): each distorted pixel samples the pinhole rendering at its undistorted position;
* motion blur along the image motion during ``exposure_s``, soft optics, exposure steps (gain
  and gamma constant over blocks of frames) and sensor noise.

With the defaults at 640x480, the map localizer with the fixed gates of commit 4f51983
(``min_inliers`` 60, ``min_inlier_share`` 0.25, ``max_reproj_px`` 1.5, ``ransac_px`` 2) fixed
134 of the 150 time-block test rows of a 1000-frame sequence (14 ``low_inlier_share``, 2
``degenerate``), no wrong fix; with the gates relaxed by hand (30, 0.10, 3, 4) 150 of 150, as
the issue reports for real Kinect data.

Pixel quantities of :class:`SensorModel` (hole width, residual shift) are given for a 640-pixel
wide image and scale with the width, so a 320x240 sequence is the same sensor at half the
resolution. The folder is in the TUM RGB-D layout (``rgb/``, ``depth/``, ``rgb.txt``,
``depth.txt``, ``groundtruth.txt`` with ``timestamp tx ty tz qx qy qz qw`` of ``T_world_cam``,
colour optical frame, world z up), with ``depth_to_color.txt`` (the 4x4 ``T_color_depth``)
beside the lists. :func:`write_rgbd_sequence` returns the truth as an :class:`RgbdSequence`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from tests.fakes.pose_images import quaternion_xyzw
from youbotloc.config.sim import SimConfig
from youbotloc.dataset.importer import TUM_DEPTH_SCALE_M
from youbotloc.sim import textures
from youbotloc.sim.render import NEAR_M, Imager, Intrinsics, Renderer, _clip_near
from youbotloc.sim.scene import Scene, _box, build_scene
from youbotloc.youbot.kinematics import rpy_matrix, transform

#: TUM RGB-D freiburg1 colour camera at 640x480: fx fy cx cy, and (k1, k2, p1, p2, k3)
TUM_FR1_INTRINSICS = (517.3, 516.5, 318.6, 255.3)
TUM_FR1_DISTORTION = (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
#: the width the pixel quantities of :class:`SensorModel` are given for
REFERENCE_WIDTH = 640
#: the room: a kitchen-sized lab (x in [-0.5, 6.0], y in [-2, 2], 2.6 m high)
ROOM = SimConfig(room_length_m=6.5, room_width_m=4.0, room_height_m=2.6, path_length_m=5.5,
                 path_width_m=1.6)
#: furniture added to the simulator's (kind, centre x, centre y, size x, size y, height), in
#: the corners away from the camera's loops: a locker, a counter, a bin, a crate
EXTRA_FURNITURE = (("locker", 5.7, -1.2, 0.5, 0.55, 1.9), ("cabinet", -0.22, 1.1, 0.5, 1.0, 0.9),
                   ("bin", 5.15, 1.75, 0.4, 0.4, 0.6), ("crate", -0.15, -1.5, 0.6, 0.7, 0.5))
#: body (x forward, y left, z up) to camera optical frame (x right, y down, z forward)
R_BODY_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
#: fast PNG settings (the encoder, not the pixels, is most of the time per frame)
_PNG = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB,
        cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]


@functools.lru_cache(maxsize=4)
def kitchen_scene(seed: int = 0) -> Scene:
    """The simulator's room for :data:`ROOM` and ``seed`` plus :data:`EXTRA_FURNITURE`."""
    base = build_scene(replace(ROOM, seed=seed))
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x4B17]))
    palette = textures.Palette(rng)
    extra = []
    for kind, cx, cy, sx, sy, h in EXTRA_FURNITURE:
        extra += _box(cx, cy, sx, sy, h, kind, rng, palette)
    return Scene(quads=base.quads + tuple(extra), x_range=base.x_range, y_range=base.y_range,
                 height=base.height, light_x=base.light_x)


def scaled_intrinsics(width: int, height: int,
                      k: tuple[float, float, float, float] = TUM_FR1_INTRINSICS,
                      size: tuple[int, int] = (640, 480)) -> tuple[float, float, float, float]:
    """``k`` (given for an image of ``size``) for a ``width`` x ``height`` image of the same
    lens (pixel centres at integer coordinates)."""
    sx, sy = width / size[0], height / size[1]
    return (k[0] * sx, k[1] * sy, (k[2] + 0.5) * sx - 0.5, (k[3] + 0.5) * sy - 0.5)


# -- the trajectory -------------------------------------------------------------------------
class CameraPath(Protocol):
    """Anything that gives the colour camera's ``T_world_cam`` (n, 4, 4) at times ``t_s``."""

    def poses(self, t_s: np.ndarray) -> np.ndarray: ...


def _wobble(rng: np.random.Generator, amp: float, f_lo: float, f_hi: float,
            k: int = 3) -> Callable[[np.ndarray], np.ndarray]:
    """A smooth function of time bounded by ``amp``: ``k`` sines of random frequency
    (``f_lo`` to ``f_hi`` Hz) and phase."""
    f = rng.uniform(f_lo, f_hi, k)
    ph = rng.uniform(0.0, 2 * math.pi, k)
    return lambda t: (amp / k) * np.sin(2 * math.pi * f[None, :] * t[:, None] + ph).sum(axis=1)


@dataclass(frozen=True)
class HandHeldPath:
    """A camera carried by hand on loops around the room's middle.

    The optical centre runs on an ellipse (``semi_axes_m`` about ``centre``, one loop per
    ``loop_s``) with a slow wander of up to ``wander_m``; the camera looks along the way it
    walks (counter-clockwise), its heading swept by up to ``yaw_sweep_deg`` twice a loop and
    wandering by ``yaw_wander_deg``; pitch stays within ``pitch_deg`` and roll within
    ``roll_deg`` (partly tied to the place on the loop, partly slow wander), and a hand shake of
    ``shake_m`` / ``shake_deg`` at 1 to 3 Hz rides on top. Every loop passes the same places
    with a slightly different view, as a person walking around a kitchen table would.
    """

    centre: tuple[float, float] = (2.75, 0.0)
    semi_axes_m: tuple[float, float] = (1.2, 0.6)
    height_m: float = 1.35
    loop_s: float = 12.0
    wander_m: float = 0.3
    yaw_sweep_deg: float = 30.0
    yaw_wander_deg: float = 20.0
    pitch_deg: float = 15.0
    roll_deg: float = 10.0
    shake_m: float = 0.003
    shake_deg: float = 0.4
    seed: int = 0

    def poses(self, t_s: np.ndarray) -> np.ndarray:
        """``T_world_cam`` (n, 4, 4), colour optical frame, at times ``t_s`` (seconds from the
        start)."""
        t = np.atleast_1d(np.asarray(t_s, np.float64))
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x7A7B]))
        slow = [_wobble(rng, a, 1 / 25, 1 / 6) for a in (self.wander_m, self.wander_m, 0.06)]
        shake = [_wobble(rng, self.shake_m, 1.0, 3.0) for _ in range(3)]
        ang = [_wobble(rng, math.radians(a), 1 / 20, 1 / 5)
               for a in (self.yaw_wander_deg, 0.25 * self.pitch_deg, 0.25 * self.roll_deg)]
        jitter = [_wobble(rng, math.radians(self.shake_deg), 1.0, 3.0) for _ in range(3)]
        ph = rng.uniform(0.0, 2 * math.pi, 3)
        th = 2 * math.pi * t / self.loop_s
        x = self.centre[0] + self.semi_axes_m[0] * np.cos(th) + slow[0](t) + shake[0](t)
        y = self.centre[1] + self.semi_axes_m[1] * np.sin(th) + slow[1](t) + shake[1](t)
        z = self.height_m + slow[2](t) + shake[2](t)
        yaw = (th + math.pi / 2 + math.radians(self.yaw_sweep_deg) * np.sin(2 * th + ph[0])
               + ang[0](t) + jitter[0](t))
        pitch = (0.75 * math.radians(self.pitch_deg) * np.sin(3 * th + ph[1]) + ang[1](t)
                 + jitter[1](t))
        roll = (0.75 * math.radians(self.roll_deg) * np.sin(2 * th + ph[2]) + ang[2](t)
                + jitter[2](t))
        out = np.tile(np.eye(4), (t.size, 1, 1))
        for i in range(t.size):
            out[i, :3, :3] = rpy_matrix(float(roll[i]), float(pitch[i]), float(yaw[i])) @ R_BODY_CAM
        out[:, :3, 3] = np.stack([x, y, z], axis=1)
        return out


# -- the sensor -----------------------------------------------------------------------------
@dataclass(frozen=True)
class SensorModel:
    """What the Kinect-type sensor does to the picture; each trait is off at its zero.

    Attributes:
        distortion: colour lens, OpenCV ``(k1, k2, p1, p2, k3)``; zeros: a pinhole image.
        depth_noise: ``sigma_z / z**2`` (1/m); 0: exact depth (still quantised to 0.2 mm).
        depth_min_m: no depth nearer than this.
        depth_max_m: no depth beyond this.
        edge_jump: a depth discontinuity: neighbours whose depths differ by more than this
            share of the nearer one.
        edge_hole_px: holes this many pixels (at 640 wide) around every discontinuity; 0: none.
        dropout: share of pixels with no depth at random.
        depth_xyz_m: the depth camera's position in the colour optical frame.
        depth_rpy_deg: its rotation (roll, pitch, yaw about the colour camera's x, y, z).
        residual_shift_px: unmodelled shift (x, y) of the depth image (at 640 wide).
        depth_offset_s: the depth frame's time after the colour frame's, on average.
        depth_jitter_s: and it varies from frame to frame by up to this either way (the two
            streams are not synchronised).
        exposure_s: exposure time of the colour frame (motion blur); 0: no blur.
        gain_range: exposure gain drawn per block of frames from this range; (1, 1): none.
        gamma_range: gamma drawn per block from this range; (1, 1): none.
        block_frames: block lengths (frames) drawn from this range.
        ramp_frames: frames over which the gain moves to the next block's.
        optics_blur_px: softness of the colour optics and demosaicing, the standard deviation
            of a Gaussian (pixels at 640 wide); 0: sharp.
        sensor_noise: colour noise, grey levels (standard deviation).
    """

    distortion: tuple[float, float, float, float, float] = TUM_FR1_DISTORTION
    depth_noise: float = 1.4e-3
    depth_min_m: float = 0.5
    depth_max_m: float = 4.5
    edge_jump: float = 0.05
    edge_hole_px: float = 2.0
    dropout: float = 0.005
    depth_xyz_m: tuple[float, float, float] = (0.025, 0.0, 0.0)
    depth_rpy_deg: tuple[float, float, float] = (0.2, -0.3, 0.1)
    residual_shift_px: tuple[float, float] = (1.5, 0.5)
    depth_offset_s: float = 0.004
    depth_jitter_s: float = 0.01
    exposure_s: float = 0.03
    gain_range: tuple[float, float] = (0.65, 1.35)
    gamma_range: tuple[float, float] = (0.9, 1.1)
    block_frames: tuple[int, int] = (20, 90)
    ramp_frames: int = 3
    optics_blur_px: float = 1.0
    sensor_noise: float = 4.0

    @classmethod
    def clean(cls) -> SensorModel:
        """Every trait off: pinhole colour, exact registered depth at the colour frame's time
        (still limited to the range and quantised), no blur, no exposure change, no noise."""
        return cls(distortion=(0.0, 0.0, 0.0, 0.0, 0.0), depth_noise=0.0, depth_min_m=0.0,
                   depth_max_m=13.0, edge_hole_px=0.0, dropout=0.0, depth_xyz_m=(0.0, 0.0, 0.0),
                   depth_rpy_deg=(0.0, 0.0, 0.0), residual_shift_px=(0.0, 0.0),
                   depth_offset_s=0.0, depth_jitter_s=0.0, exposure_s=0.0,
                   gain_range=(1.0, 1.0), gamma_range=(1.0, 1.0), optics_blur_px=0.0,
                   sensor_noise=0.0)

    @property
    def t_color_depth(self) -> np.ndarray:
        """The depth camera's pose in the colour optical frame (4x4)."""
        return transform(self.depth_xyz_m, [math.radians(a) for a in self.depth_rpy_deg])

    def exposure(self, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame gain and gamma (n,): constant over blocks, ramped at each change."""
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xE7905]))
        gain, gamma = np.ones(n), np.ones(n)
        i, g0, y0 = 0, 1.0, 1.0
        while i < n:
            length = int(rng.integers(self.block_frames[0], self.block_frames[1] + 1))
            g1 = float(rng.uniform(*self.gain_range))
            y1 = float(rng.uniform(*self.gamma_range))
            ramp = np.minimum(1.0, (np.arange(length) + 1) / max(1, self.ramp_frames))
            if i == 0:
                ramp[:] = 1.0
            j = min(n, i + length)
            gain[i:j] = (g0 + (g1 - g0) * ramp)[: j - i]
            gamma[i:j] = (y0 + (y1 - y0) * ramp)[: j - i]
            i, g0, y0 = j, g1, y1
        return gain, gamma


def depth_image(scene: Scene, k: Intrinsics, t_world_cam: np.ndarray) -> np.ndarray:
    """Exact depth (metres along the optical axis, float32, 0 where no quad) of every pixel of
    a pinhole camera at ``t_world_cam``: a z-buffer over the scene's quads.

    Each quad facing the camera is clipped to the near plane and projected; a pixel centre
    lies in it by the half-plane test of each projected edge, and its inverse depth is linear
    in the pixel coordinates (the quad is a plane), so the nearest quad wins exactly.
    """
    w, h = k.width, k.height
    t_cw = np.linalg.inv(t_world_cam)
    cam = t_world_cam[:3, 3]
    pc = np.einsum("ij,nkj->nki", t_cw[:3, :3], scene.corners) + t_cw[:3, 3]
    n_c = scene.normals @ t_cw[:3, :3].T
    d_c = np.einsum("nj,nj->n", n_c, pc[:, 0])  # plane n_c . X = d_c (negative when facing)
    front = np.einsum("nj,nj->n", scene.normals, cam - scene.corners[:, 0]) > 1e-9
    ahead = pc[..., 2] >= NEAR_M
    inv = np.zeros((h, w), np.float32)
    us = np.arange(w, dtype=np.float32)
    vs = np.arange(h, dtype=np.float32)
    for i in np.flatnonzero(front & ahead.any(axis=1)):
        poly = pc[i] if ahead[i].all() else _clip_near(pc[i], NEAR_M)
        if len(poly) < 3:
            continue
        uv = np.stack([k.fx * poly[:, 0] / poly[:, 2] + k.cx,
                       k.fy * poly[:, 1] / poly[:, 2] + k.cy], axis=1)
        x0, x1 = max(0, math.ceil(uv[:, 0].min())), min(w - 1, math.floor(uv[:, 0].max()))
        y0, y1 = max(0, math.ceil(uv[:, 1].min())), min(h - 1, math.floor(uv[:, 1].max()))
        if x1 < x0 or y1 < y0:
            continue
        uu, vv = us[None, x0:x1 + 1], vs[y0:y1 + 1, None]
        nx, ny, nz = n_c[i] / d_c[i]
        cand = (nx / k.fx) * uu + (ny / k.fy) * vv + (nz - nx * k.cx / k.fx - ny * k.cy / k.fy)
        sign = 1.0 if _area2(uv) > 0 else -1.0
        inside = np.ones(cand.shape, bool)
        for a, b in zip(uv, np.roll(uv, -1, axis=0)):
            dx, dy = b - a
            length = math.hypot(dx, dy)
            if length < 1e-9:
                continue
            ex, ey = -sign * dy / length, sign * dx / length  # inward normal of the edge
            inside &= (ex * uu + ey * vv) >= (ex * a[0] + ey * a[1])
        roi = inv[y0:y1 + 1, x0:x1 + 1]
        upd = inside & (cand > roi)
        roi[upd] = cand[upd]
    with np.errstate(divide="ignore"):
        return np.where(inv > 0, 1.0 / inv, 0.0).astype(np.float32)


def _area2(uv: np.ndarray) -> float:
    """Twice the signed (shoelace) area of a polygon (n, 2): positive when its inside lies to
    the left of each edge, i.e. along ``(-dy, dx)``."""
    x, y = uv[:, 0], uv[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def depth_edges(z: np.ndarray, jump: float) -> np.ndarray:
    """Pixels (bool) on a depth discontinuity: a 4-neighbour whose depth differs by more than
    ``jump`` times the nearer one (a neighbour without depth counts as infinitely far)."""
    e = np.zeros(z.shape, bool)
    for axis in (0, 1):
        a = z[:-1, :] if axis == 0 else z[:, :-1]
        b = z[1:, :] if axis == 0 else z[:, 1:]
        near, far = np.minimum(a, b), np.maximum(a, b)
        step = (far - near > jump * near) & (far > 0)
        if axis == 0:
            e[:-1, :] |= step
            e[1:, :] |= step
        else:
            e[:, :-1] |= step
            e[:, 1:] |= step
    return e


def _undistort_maps(k: tuple[float, float, float, float], dist: tuple[float, ...], width: int,
                    height: int) -> tuple[np.ndarray, np.ndarray]:
    """For each pixel of the distorted image, where it lies in the pinhole image (float32)."""
    fx, fy, cx, cy = k
    km = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    uu, vv = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pts = np.stack([uu.ravel(), vv.ravel()], axis=1)[:, None, :]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    und = cv2.undistortPoints(pts, km, np.asarray(dist, np.float64), None, None, km, crit)
    und = und.reshape(height, width, 2).astype(np.float32)
    return und[..., 0], und[..., 1]


def blur_kernel(flow_px: np.ndarray) -> np.ndarray | None:
    """A normalised line kernel along the image motion ``flow_px`` (dx, dy) during the
    exposure; None when the motion is under half a pixel."""
    length = float(np.hypot(*flow_px))
    if length < 0.5:
        return None
    r = int(math.ceil(length / 2)) + 1
    size = 2 * r + 1
    img = np.zeros((size, size), np.float32)
    n = max(2, int(math.ceil(length * 4)))
    s = np.linspace(-0.5, 0.5, n)
    px = r + s * flow_px[0]
    py = r + s * flow_px[1]
    x0, y0 = np.floor(px).astype(int), np.floor(py).astype(int)
    fx, fy = px - x0, py - y0
    for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                        (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(img, (y0 + dy, x0 + dx), wgt.astype(np.float32))
    return img / img.sum()


class RgbdCamera:
    """The colour and depth cameras of one sensor looking at ``scene``.

    Args:
        scene: the world.
        width: image width, pixels.
        height: image height, pixels.
        sensor: the degradations; pixel quantities are scaled from 640 wide to ``width``.
        intrinsics: ``fx fy cx cy`` of both cameras (default: TUM fr1's, scaled).
        seed: seed of the noise.
    """

    def __init__(self, scene: Scene, width: int, height: int, sensor: SensorModel, *,
                 intrinsics: tuple[float, float, float, float] | None = None,
                 seed: int = 0) -> None:
        self.scene = scene
        self.width, self.height = width, height
        self.sensor = sensor
        self.seed = seed
        self.k = intrinsics or scaled_intrinsics(width, height)
        fx, fy, cx, cy = self.k
        self.scale = width / REFERENCE_WIDTH
        self.shift_px = (sensor.residual_shift_px[0] * self.scale,
                         sensor.residual_shift_px[1] * self.scale)
        self.hole_px = int(round(sensor.edge_hole_px * self.scale))
        self.soft_px = sensor.optics_blur_px * self.scale
        self.t_color_depth = sensor.t_color_depth
        #: the depth camera as rendered: the residual shift moves its principal point
        self.depth_k = Intrinsics(width, height, fx, fy, cx + self.shift_px[0],
                                  cy + self.shift_px[1])
        self._maps: tuple[np.ndarray, np.ndarray] | None = None
        pad = 0
        if any(sensor.distortion):
            mx, my = _undistort_maps(self.k, sensor.distortion, width, height)
            over = max(0.0, -float(mx.min()), float(mx.max()) - (width - 1),
                       -float(my.min()), float(my.max()) - (height - 1))
            pad = int(math.ceil(over)) + 2
            self._maps = (mx + pad, my + pad)
        self.pad = pad
        self.renderer = Renderer(scene, Intrinsics(width + 2 * pad, height + 2 * pad, fx, fy,
                                                   cx + pad, cy + pad))
        self.imager = Imager(width, height, sensor.sensor_noise, seed)

    def depth_metres(self, t_world_depth: np.ndarray) -> np.ndarray:
        """The exact depth image (float32 m, 0: no surface) the depth camera at
        ``t_world_depth`` sees (its residual shift included)."""
        return depth_image(self.scene, self.depth_k, t_world_depth)

    def depth_png(self, z: np.ndarray, key: int) -> np.ndarray:
        """Exact depth ``z`` as the sensor delivers it: uint16, metres / ``TUM_DEPTH_SCALE_M``."""
        s = self.sensor
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, key, 0xD3]))
        out = z.copy()
        if s.depth_noise > 0:
            out += rng.standard_normal(z.shape, dtype=np.float32) * (s.depth_noise * z * z)
        bad = (z < s.depth_min_m) | (z > s.depth_max_m) | (z <= 0)
        if self.hole_px > 0:
            e = depth_edges(z, s.edge_jump).astype(np.uint8)
            kern = np.ones((2 * self.hole_px + 1, 2 * self.hole_px + 1), np.uint8)
            bad |= cv2.dilate(e, kern) > 0
        if s.dropout > 0:
            bad |= rng.random(z.shape, dtype=np.float32) < s.dropout
        out[bad] = 0.0
        return np.clip(np.rint(out / TUM_DEPTH_SCALE_M), 0, 65535).astype(np.uint16)

    def image_motion(self, t_a: np.ndarray, t_b: np.ndarray, depth_m: float) -> np.ndarray:
        """Mean pixel motion (dx, dy) of points ``depth_m`` in front of a 3x3 grid of pixels
        when the colour camera moves from ``t_a`` to ``t_b``."""
        fx, fy, cx, cy = self.k
        g = np.array([0.2, 0.5, 0.8])
        u, v = np.meshgrid(g * (self.width - 1), g * (self.height - 1))
        p = np.stack([(u.ravel() - cx) / fx * depth_m, (v.ravel() - cy) / fy * depth_m,
                      np.full(9, depth_m), np.ones(9)])
        pw = t_a @ p
        pb = np.linalg.inv(t_b) @ pw
        ub = fx * pb[0] / pb[2] + cx
        vb = fy * pb[1] / pb[2] + cy
        return np.array([np.mean(ub - u.ravel()), np.mean(vb - v.ravel())])

    def color(self, t_world_cam: np.ndarray, *, blur_px: np.ndarray | None = None,
              gain: float = 1.0, gamma: float = 1.0, key: int = 0) -> np.ndarray:
        """The colour frame (BGR uint8) from ``t_world_cam``: pinhole rendering, lens
        distortion, motion blur ``blur_px`` (the image motion during the exposure),
        ``gain * 255 * (I / 255) ** gamma`` and sensor noise."""
        img = self.renderer.render(t_world_cam)
        if self._maps is not None:
            img = cv2.remap(img, self._maps[0], self._maps[1], cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE)
        kern = None if blur_px is None else blur_kernel(blur_px)
        if kern is not None:
            img = cv2.filter2D(img, -1, kern, borderType=cv2.BORDER_REPLICATE)
        if self.soft_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.soft_px, borderType=cv2.BORDER_REPLICATE)
        if gamma != 1.0:
            lut = np.clip(np.rint(255.0 * (np.arange(256) / 255.0) ** gamma), 0, 255)
            img = cv2.LUT(img, lut.astype(np.uint8))
        return self.imager.apply(img, gain, key)


# -- the sequence ---------------------------------------------------------------------------
@dataclass(frozen=True)
class RgbdSequence:
    """A written sequence and its truth.

    Attributes:
        root: the TUM RGB-D folder.
        width: image width, pixels.
        height: image height, pixels.
        intrinsics: ``fx fy cx cy`` of the colour camera (and of the depth camera).
        distortion: the colour lens, OpenCV ``(k1, k2, p1, p2, k3)``.
        t_color_depth: the depth camera's pose in the colour optical frame (4x4).
        depth_scale_m: metres per depth PNG unit (TUM: 1/5000).
        residual_shift_px: the unmodelled shift of the depth image, pixels of this image.
        t_rgb_ns: colour frame times, ns on the TUM clock (as written to ``rgb.txt``).
        t_depth_ns: depth frame times, ns on the TUM clock (``depth.txt``).
        t_world_cam: the colour camera's true pose per frame (n, 4, 4), optical frame.
        t_world_depth: the depth camera's true pose per depth frame (n, 4, 4).
        gain: the exposure gain per frame.
        gamma: the gamma per frame.
        blur_px: the image motion (dx, dy) during each colour frame's exposure.
        sensor: the sensor model used (pixel quantities at 640 wide).
    """

    root: Path
    width: int
    height: int
    intrinsics: tuple[float, float, float, float]
    distortion: tuple[float, float, float, float, float]
    t_color_depth: np.ndarray
    depth_scale_m: float
    residual_shift_px: tuple[float, float]
    t_rgb_ns: np.ndarray
    t_depth_ns: np.ndarray
    t_world_cam: np.ndarray
    t_world_depth: np.ndarray
    gain: np.ndarray
    gamma: np.ndarray
    blur_px: np.ndarray
    sensor: SensorModel = field(default_factory=SensorModel)

    @property
    def extrinsic_path(self) -> Path:
        """``depth_to_color.txt``: the 4x4 ``T_color_depth``, beside the lists."""
        return self.root / "depth_to_color.txt"

    @property
    def intrinsics_arg(self) -> str:
        """``fx fy cx cy`` as ``dataset import --intrinsics`` takes it."""
        return " ".join(f"{v:.6g}" for v in self.intrinsics)

    @property
    def distortion_arg(self) -> str:
        """``k1 k2 p1 p2 k3`` (OpenCV order)."""
        return " ".join(f"{v:.6g}" for v in self.distortion)


def _write_png(path: Path, img: np.ndarray) -> None:
    if not cv2.imwrite(str(path), img, _PNG):
        raise OSError(f"{path}: cannot write the image")


def _stamp(t_ns: int) -> str:
    us = t_ns // 1000
    return f"{us // 1_000_000}.{us % 1_000_000:06d}"


def write_rgbd_sequence(root: str | Path, frames: int = 600, *, width: int = 640,
                        height: int = 480, fps: float = 30.0, seed: int = 0,
                        sensor: SensorModel | None = None, path: CameraPath | None = None,
                        scene: Scene | None = None,
                        intrinsics: tuple[float, float, float, float] | None = None,
                        t0_ns: int = 1_305_031_102_000_000_000) -> RgbdSequence:
    """Write ``frames`` colour and depth frames at ``fps`` into the folder ``root`` (created;
    files in it are replaced) and return the truth.

    Args:
        root: the sequence folder.
        frames: number of colour (and depth) frames.
        width: image width (640: the sensor's own).
        height: image height.
        fps: frame rate.
        seed: seed of the scene, the path (unless ``path`` is given) and every random trait.
        sensor: the degradations (default :class:`SensorModel`; :meth:`SensorModel.clean`).
        path: the camera's path (default ``HandHeldPath(seed=seed)``).
        scene: the world (default :func:`kitchen_scene`).
        intrinsics: ``fx fy cx cy`` (default TUM fr1's, scaled to the size).
        t0_ns: the first frame's time on the TUM clock (ns; written with microseconds).
    """
    if frames < 1 or width < 8 or height < 8 or not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"need frames >= 1, an image of at least 8x8 and fps > 0, got "
                         f"{frames} frames, {width}x{height}, {fps} fps")
    root = Path(root)
    sensor = sensor or SensorModel()
    path = path or HandHeldPath(seed=seed)
    cam = RgbdCamera(scene or kitchen_scene(seed), width, height, sensor, intrinsics=intrinsics,
                     seed=seed)
    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(exist_ok=True)
    tau = np.arange(frames) / fps
    t_rgb = (t0_ns + np.rint(tau * 1e6).astype(np.int64) * 1000).astype(np.int64)
    jit = np.random.default_rng(np.random.SeedSequence([seed, 0x5C])).uniform(-1, 1, frames)
    off_us = np.rint((sensor.depth_offset_s + sensor.depth_jitter_s * jit) * 1e6).astype(np.int64)
    t_dep = t_rgb + off_us * 1000
    poses = path.poses(tau)
    t_cd = cam.t_color_depth
    dposes = path.poses(tau + off_us * 1e-6) @ t_cd
    half = sensor.exposure_s / 2
    if half > 0:
        before, after = path.poses(tau - half), path.poses(tau + half)
    gain, gamma = sensor.exposure(frames, seed)
    blur = np.zeros((frames, 2))
    rgb_l, dep_l = ["# color images", "# timestamp filename"], ["# depth maps",
                                                                "# timestamp filename"]
    gt_l = ["# ground truth trajectory (colour camera, optical frame, world z up)",
            "# timestamp tx ty tz qx qy qz qw"]
    pending: list[Future[None]] = []
    with ThreadPoolExecutor(max_workers=1) as writer:  # PNG encoding beside the rendering
        for i in range(frames):
            z = cam.depth_metres(dposes[i])
            if half > 0:
                valid = z[::8, ::8]
                valid = valid[valid > 0]
                med = float(np.median(valid)) if valid.size else 2.0
                blur[i] = cam.image_motion(before[i], after[i], med)
            img = cam.color(poses[i], blur_px=blur[i] if half > 0 else None,
                            gain=float(gain[i]), gamma=float(gamma[i]), key=i)
            sr, sd = _stamp(int(t_rgb[i])), _stamp(int(t_dep[i]))
            pending.append(writer.submit(_write_png, root / "rgb" / f"{sr}.png", img))
            pending.append(writer.submit(_write_png, root / "depth" / f"{sd}.png",
                                         cam.depth_png(z, i)))
            rgb_l.append(f"{sr} rgb/{sr}.png")
            dep_l.append(f"{sd} depth/{sd}.png")
            q = quaternion_xyzw(poses[i, :3, :3])
            gt_l.append(f"{sr} " + " ".join(f"{v:.9f}" for v in (*poses[i, :3, 3], *q)))
            if len(pending) > 8:
                pending.pop(0).result()
                pending.pop(0).result()
        for f in pending:
            f.result()
    for name, lines in (("rgb.txt", rgb_l), ("depth.txt", dep_l), ("groundtruth.txt", gt_l)):
        (root / name).write_text("\n".join(lines) + "\n")
    seq = RgbdSequence(root=root, width=width, height=height, intrinsics=cam.k,
                       distortion=sensor.distortion, t_color_depth=t_cd,
                       depth_scale_m=TUM_DEPTH_SCALE_M, residual_shift_px=cam.shift_px,
                       t_rgb_ns=t_rgb, t_depth_ns=t_dep, t_world_cam=poses,
                       t_world_depth=dposes, gain=gain, gamma=gamma, blur_px=blur,
                       sensor=sensor)
    np.savetxt(seq.extrinsic_path, t_cd, fmt="%.12f",
               header="T_color_depth: the depth camera's pose in the colour optical frame (m)")
    return seq
