"""Rendering the scene from a camera pose: one homography per quad, painter's order.

Every quad is a plane, so the map from its texture to the image is a 3x3 homography
``H = K [R | t] M`` (:meth:`Quad.texture_map` gives ``M``). Each visible quad is warped with
``cv2.warpPerspective`` into its bounding box only, with a transparent border, so only its own
pixels are written. Quads that cross the camera's near plane are clipped in 3D first and
composited through a mask of the clipped polygon (their homography would otherwise fold the part
behind the camera into the picture). The room's own faces never hide each other from inside a
convex room, so they are drawn in any order; furniture is drawn after them, far to near.

:func:`raycast_reference` is the plain per-pixel numpy ray cast of the same scene: the baseline of
``bench/render.py`` and an independent check of the fast renderer in the tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from youbotloc.sim.scene import PAD, Scene

#: ZED 2 at VGA: about 90 degrees horizontal field of view.
ZED_HFOV_DEG = 90.0
#: ZED stereo baseline, metres (right eye is +x in the left eye's optical frame).
ZED_BASELINE_M = 0.12
NEAR_M = 0.03


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (no distortion: the ZED delivers rectified images)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float = ZED_HFOV_DEG) -> Intrinsics:
        """Square pixels, principal point at the centre, horizontal field of view ``hfov_deg``."""
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def _clip_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon (n, 3) to ``z >= near``."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


class Renderer:
    """Draws a :class:`Scene` through a pinhole camera.

    Args:
        scene: the world.
        intrinsics: image size and focal lengths.
        background: BGR colour behind everything (only visible through seams).
    """

    def __init__(self, scene: Scene, intrinsics: Intrinsics,
                 background: tuple[int, int, int] = (150, 155, 160)) -> None:
        self.scene = scene
        self.K = intrinsics.matrix
        self.intrinsics = intrinsics
        self.background = background
        self._textures = [q.texture for q in scene.quads]
        self._shell_idx = np.flatnonzero(scene.shell_mask)
        self._obj_idx = np.flatnonzero(~scene.shell_mask)
        self._tmp = np.empty((intrinsics.height, intrinsics.width, 3), np.uint8)
        self._mask = np.empty((intrinsics.height, intrinsics.width), np.uint8)

    def render(self, t_world_cam: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The noise-free image (BGR uint8, ``(height, width, 3)``) seen from ``t_world_cam``.

        Args:
            t_world_cam: 4x4 camera pose in the world, optical frame (z forward, x right,
                y down).
            out: optional image to draw into (same shape), reused to save allocations.
        """
        w, h = self.intrinsics.width, self.intrinsics.height
        img = out if out is not None else np.empty((h, w, 3), np.uint8)
        img[:] = self.background
        t_cw = np.linalg.inv(t_world_cam)
        cam = t_world_cam[:3, 3]
        sc = self.scene
        pc = np.einsum("ij,nkj->nki", t_cw[:3, :3], sc.corners) + t_cw[:3, 3]  # (N, 4, 3)
        z = pc[..., 2]
        front = np.einsum("nj,nj->n", sc.normals, cam - sc.corners[:, 0]) > 1e-9
        ahead = z >= NEAR_M
        straddle = front & ahead.any(axis=1) & ~ahead.all(axis=1)
        whole = front & ahead.all(axis=1)
        # bounding boxes of the quads wholly in front, all at once; off-screen ones are culled
        with np.errstate(divide="ignore", invalid="ignore"):
            uvw = pc @ self.K.T
            uv = uvw[..., :2] / uvw[..., 2:3]
        lo = np.floor(uv.min(axis=1)).astype(np.int64)
        hi = np.ceil(uv.max(axis=1)).astype(np.int64) + 1
        box = np.concatenate([np.maximum(lo, 0), np.minimum(hi, (w, h))], axis=1)  # x0 y0 x1 y1
        on_screen = (box[:, 2] > box[:, 0]) & (box[:, 3] > box[:, 1])
        draw = (whole & on_screen) | straddle
        homs = np.einsum("ij,njk->nik", self.K @ t_cw[:3], sc.maps)  # texture px -> image px
        order = [int(i) for i in self._shell_idx if draw[i]]
        obj = [int(i) for i in self._obj_idx if draw[i]]
        if obj:
            d = np.linalg.norm(sc.corners[obj].mean(axis=1) - cam, axis=1)
            order += [obj[j] for j in np.argsort(-d)]
        boxes = box.tolist()
        for i in order:
            if straddle[i]:
                self._draw_clipped(img, i, pc[i], homs[i])
            else:
                x0, y0, x1, y1 = boxes[i]
                hs = homs[i].copy()
                hs[0] -= x0 * hs[2]
                hs[1] -= y0 * hs[2]
                cv2.warpPerspective(self._textures[i], hs, (x1 - x0, y1 - y0),
                                    dst=img[y0:y1, x0:x1], flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_TRANSPARENT)
        return img

    def _draw_clipped(self, img: np.ndarray, i: int, pc: np.ndarray, hom: np.ndarray) -> None:
        """A quad that crosses the near plane: clip it, warp, composite through its mask."""
        w, h = self.intrinsics.width, self.intrinsics.height
        poly = _clip_near(pc, NEAR_M)
        if len(poly) < 3:
            return
        uv = (poly @ self.K.T)
        uv = uv[:, :2] / uv[:, 2:3]
        x0 = max(0, int(math.floor(uv[:, 0].min())))
        y0 = max(0, int(math.floor(uv[:, 1].min())))
        x1 = min(w, int(math.ceil(uv[:, 0].max())) + 1)
        y1 = min(h, int(math.ceil(uv[:, 1].max())) + 1)
        if x1 <= x0 or y1 <= y0:
            return
        hs = hom.copy()
        hs[0] -= x0 * hs[2]
        hs[1] -= y0 * hs[2]
        roi = img[y0:y1, x0:x1]
        size = (x1 - x0, y1 - y0)
        tmp = self._tmp[: size[1], : size[0]]
        tmp[:] = roi
        cv2.warpPerspective(self._textures[i], hs, size, dst=tmp, flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_TRANSPARENT)
        mask = self._mask[: size[1], : size[0]]
        mask[:] = 0
        pts = np.clip(uv - (x0, y0), -1e6, 1e6)
        cv2.fillConvexPoly(mask, np.round(pts * 16).astype(np.int32), 255, cv2.LINE_8, 4)
        cv2.copyTo(tmp, mask, roi)


_M64 = (1 << 64) - 1


def _mix64(x: int) -> int:
    """splitmix64's finaliser: a cheap, well-mixed integer hash."""
    x = (x + 0x9E3779B97F4A7C15) & _M64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _M64
    return x ^ (x >> 31)


class Imager:
    """Exposure changes and sensor noise on top of a rendered image, deterministic per key.

    A bank of Gaussian noise images somewhat larger than the frame is drawn once; each frame
    takes one of them at an offset chosen by ``key``, then ``out = gain * img + noise`` in one
    saturating OpenCV pass.

    Args:
        width: image width.
        height: image height.
        sensor_noise: noise standard deviation, grey levels.
        seed: seed of the noise bank and of the per-key choices.
    """

    BANK = 4
    MARGIN = 32

    def __init__(self, width: int, height: int, sensor_noise: float, seed: int) -> None:
        self.seed = seed
        self.sensor_noise = sensor_noise
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x1A6E]))
        shape = (self.BANK, height + self.MARGIN, width + self.MARGIN, 3)
        self._bank = None
        if sensor_noise > 0:
            self._bank = np.clip(np.rint(rng.normal(128.0, sensor_noise, shape)), 0, 255).astype(
                np.uint8)
        self.width, self.height = width, height

    def apply(self, img: np.ndarray, gain: float, key: int) -> np.ndarray:
        """``img`` scaled by ``gain`` plus this key's noise, as a new uint8 image."""
        if self._bank is None:
            return cv2.convertScaleAbs(img, alpha=gain)
        h = _mix64(_mix64(self.seed) ^ key)
        b, dy, dx = h % self.BANK, (h >> 16) % self.MARGIN, (h >> 32) % self.MARGIN
        noise = self._bank[b, dy:dy + self.height, dx:dx + self.width]
        return cv2.addWeighted(img, gain, noise, 1.0, -128.0)


def raycast_reference(scene: Scene, intrinsics: Intrinsics,
                      t_world_cam: np.ndarray,
                      background: tuple[int, int, int] = (150, 155, 160)) -> np.ndarray:
    """The same image by a plain per-pixel numpy ray cast against every quad (nearest texel).

    Slow on purpose: it is the baseline the fast renderer is measured against, and an
    independent oracle for its geometry.
    """
    w, h = intrinsics.width, intrinsics.height
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d_cam = np.stack([(uu - intrinsics.cx) / intrinsics.fx, (vv - intrinsics.cy) / intrinsics.fy,
                      np.ones_like(uu)], axis=-1).reshape(-1, 3)
    d = (d_cam @ t_world_cam[:3, :3].T).astype(np.float32)
    cam = t_world_cam[:3, 3]
    best = np.full(len(d), np.inf, np.float32)
    idx = np.full(len(d), -1)
    aa = np.zeros(len(d), np.float32)
    bb = np.zeros(len(d), np.float32)
    for i, q in enumerate(scene.quads):
        n = np.cross(q.u, q.v)
        rel0 = cam - q.origin
        # one matrix product gives, per pixel, d.n, d.u/|u|^2 and d.v/|v|^2
        m = np.stack([n, q.u / (q.u @ q.u), q.v / (q.v @ q.v)], axis=1).astype(np.float32)
        dn, du, dv = (d @ m).T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.float32(-(rel0 @ n)) / dn
        a = np.float32(rel0 @ q.u / (q.u @ q.u)) + t * du
        b = np.float32(rel0 @ q.v / (q.v @ q.v)) + t * dv
        hit = (t > NEAR_M) & (t < best) & (a >= 0) & (a < 1) & (b >= 0) & (b < 1)
        best[hit] = t[hit]
        idx[hit] = i
        aa[hit] = a[hit]
        bb[hit] = b[hit]
    out = np.empty((len(d), 3), np.uint8)
    out[:] = background
    for i, q in enumerate(scene.quads):
        sel = idx == i
        if not sel.any():
            continue
        th, tw = q.texture.shape[0] - 2 * PAD, q.texture.shape[1] - 2 * PAD
        cols = np.clip((aa[sel] * tw).astype(int), 0, tw - 1) + PAD
        rows = np.clip((bb[sel] * th).astype(int), 0, th - 1) + PAD
        out[sel] = q.texture[rows, cols]
    return out.reshape(h, w, 3)
