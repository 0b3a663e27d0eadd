"""A tiny ray-cast lab for model tests: images whose content depends on the camera pose.

The room is a rectangle ``[0, L] x [0, W]`` with blocky, seeded wall textures, a tiled floor and
a plain ceiling; the camera sits at ``cam_h`` metres looking horizontally. One column is one
ray (a 2.5-D ray caster), so a 96x54 frame takes well under a millisecond. Used when the
simulator's renderer (``youbotloc.sim``) is not wanted or not there.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from youbotloc.dataset.format import (
    DEFAULT_BLOCK_PATTERN,
    DatasetWriter,
    LabelRow,
    random_split,
    time_block_split,
)


class Room:
    """Seeded room: ``render(x, y, yaw_rad)`` -> BGR uint8 image."""

    def __init__(self, length: float = 12.0, width: float = 3.0, height: float = 2.6,
                 cam_h: float = 0.6, fov_deg: float = 90.0, seed: int = 0,
                 cell_m: float = 0.25) -> None:
        self.L, self.W, self.H, self.cam_h = length, width, height, cam_h
        self.fov = math.radians(fov_deg)
        self.cell = cell_m
        rng = np.random.default_rng(seed)
        self.walls = [(0, length), (0, width), (0, length), (0, width)]  # y=0, x=L, y=W, x=0
        self.perim = 2 * (length + width)
        nu = int(math.ceil(self.perim / cell_m)) + 1
        nz = int(math.ceil(height / cell_m)) + 1
        base = rng.integers(40, 220, size=(1, nu, 3))
        jitter = rng.integers(-35, 36, size=(nz, nu, 3))
        self.tex = np.clip(base + jitter, 0, 255).astype(np.uint8)
        self.tex[0] = 60  # skirting board
        self.floor = rng.integers(70, 190, size=(64, 16, 1)).repeat(3, axis=2).astype(np.uint8)

    def _cast(self, x: float, y: float, yaw: float, width: int, height: int
              ) -> tuple[float, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                         np.ndarray]:
        """One ray per column: focal length, cy, the column's angle and heading, the wall
        coordinate ``u`` it hits, the forward (optical-axis) distance to it, the row indices."""
        f = (width / 2) / math.tan(self.fov / 2)
        cx, cy = (width - 1) / 2, (height - 1) / 2
        cols = np.arange(width)
        rel = np.arctan((cx - cols) / f)
        a = yaw + rel
        dx, dy = np.cos(a), np.sin(a)
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(dx > 0, (self.L - x) / dx, np.where(dx < 0, -x / dx, np.inf))
            ty = np.where(dy > 0, (self.W - y) / dy, np.where(dy < 0, -y / dy, np.inf))
        hit_x = tx < ty  # hits an x = const wall
        t = np.minimum(tx, ty)
        px, py = x + t * dx, y + t * dy
        u = np.where(hit_x, np.where(dx > 0, self.L + py, 2 * self.L + self.W + (self.W - py)),
                     np.where(dy < 0, px, self.L + self.W + (self.L - px)))
        dperp = np.maximum(t * np.cos(rel), 1e-3)
        rows = np.arange(height)[:, None]
        return f, cy, rel, a, u, dperp, rows

    def intrinsics(self, width: int, height: int) -> tuple[float, float, float, float]:
        """``(fx, fy, cx, cy)`` of the pinhole camera :meth:`render` draws."""
        f = (width / 2) / math.tan(self.fov / 2)
        return f, f, (width - 1) / 2, (height - 1) / 2

    def depth(self, x: float, y: float, yaw: float, width: int, height: int) -> np.ndarray:
        """Depth (metres along the optical axis, float64) of every pixel of :meth:`render`."""
        f, cy, _rel, _a, _u, dperp, rows = self._cast(x, y, yaw, width, height)
        z = self.cam_h + (cy - rows) * dperp[None, :] / f
        with np.errstate(divide="ignore", invalid="ignore"):
            floor = self.cam_h * f / (rows - cy)
            ceiling = (self.H - self.cam_h) * f / (cy - rows)
        d = np.broadcast_to(dperp[None, :], z.shape).copy()
        d = np.where(z < 0, np.broadcast_to(floor, z.shape), d)
        return np.where(z > self.H, np.broadcast_to(ceiling, z.shape), d)

    def render(self, x: float, y: float, yaw: float, width: int, height: int,
               gain: float = 1.0, noise: float = 0.0,
               rng: np.random.Generator | None = None) -> np.ndarray:
        f, cy, rel, a, u, dperp, rows = self._cast(x, y, yaw, width, height)
        z = self.cam_h + (cy - rows) * dperp[None, :] / f
        img = np.empty((height, width, 3), np.uint8)
        wall = (z >= 0) & (z <= self.H)
        ui = np.clip((u / self.cell).astype(np.int64), 0, self.tex.shape[1] - 1)
        zi = np.clip((z / self.cell).astype(np.int64), 0, self.tex.shape[0] - 1)
        img[wall] = self.tex[zi, np.broadcast_to(ui, z.shape)][wall]
        img[(z > self.H)] = (200, 200, 195)
        floor = z < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            d = self.cam_h * f / np.maximum(rows - cy, 1e-3) / np.cos(rel)[None, :]
        fx = x + d * np.cos(a)[None, :]
        fy = y + d * np.sin(a)[None, :]
        tx = np.floor(fx / 0.5).astype(np.int64) % self.floor.shape[0]
        ty = np.floor(fy / 0.5).astype(np.int64) % self.floor.shape[1]
        img[floor] = self.floor[tx[floor], ty[floor]]  # tiles of seeded grey levels
        out = img.astype(np.float32) * gain
        if noise > 0:
            out += (rng or np.random.default_rng()).normal(0, noise, out.shape)
        return np.clip(out, 0, 255).astype(np.uint8)

    def t_world_cam(self, x: float, y: float, yaw: float) -> np.ndarray:
        """The 4x4 camera-to-room transform (optical frame: x right, y down, z forward) of the
        camera :meth:`render` draws, written out by hand (room frame z up)."""
        c, s = math.cos(yaw), math.sin(yaw)
        t = np.eye(4)
        t[:3, 0] = (s, -c, 0.0)    # image right
        t[:3, 1] = (0.0, 0.0, -1.0)  # image down
        t[:3, 2] = (c, s, 0.0)     # optical axis, horizontal at heading yaw
        t[:3, 3] = (x, y, self.cam_h)
        return t


def smooth_image(x: float, y: float, yaw: float, width: int, height: int, length: float,
                 room_width: float) -> np.ndarray:
    """A plain synthetic frame whose content depends smoothly on the pose: red ramps with x,
    green with y, a blue sinusoid whose phase is the yaw. Easy to learn, for quick tests."""
    c = np.linspace(0.0, 1.0, width)[None, :]
    r = np.linspace(0.0, 1.0, height)[:, None]
    img = np.empty((height, width, 3), np.float64)
    img[..., 2] = 30 + 190 * (x / length) * (0.5 + 0.5 * c) + 0 * r
    img[..., 1] = 30 + 190 * (y / room_width) * (0.5 + 0.5 * r) + 0 * c
    img[..., 0] = 128 + 100 * np.sin(2 * np.pi * c + yaw) + 0 * r
    return np.clip(img, 0, 255).astype(np.uint8)


def shuttle(n: int, fps: float = 5.0, seed: int = 0, length: float = 12.0,
            width: float = 3.0, speed: float = 0.3) -> np.ndarray:
    """(n, 4) of t_s, x, y, yaw_rad: back and forth along the room, weaving and turning."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    span = length - 1.5
    s = (t * speed) % (2 * span)
    going = s < span
    x = 0.75 + np.where(going, s, 2 * span - s)
    phase = rng.uniform(0, 2 * np.pi, size=64)
    lap = np.minimum((t * speed // span).astype(int), 63)
    y = width / 2 + 0.6 * np.sin(2 * np.pi * x / 4.0 + phase[lap])
    yaw = np.where(going, 0.0, np.pi) + 0.5 * np.sin(0.35 * t + phase[lap])
    yaw = np.remainder(yaw + np.pi, 2 * np.pi) - np.pi
    return np.stack([t, x, y, yaw], axis=1)


def write_dataset(root: str | Path, n: int = 300, width: int = 64, height: int = 48,
                  fps: float = 5.0, seed: int = 0, pattern: str = DEFAULT_BLOCK_PATTERN,
                  camera: dict | None = None, noise: float = 2.0, speed: float = 0.3,
                  length: float = 12.0, kind: str = "room") -> Path:
    """A dataset folder with ``n`` frames on a shuttle route, both splits written.

    ``kind``: ``room`` (ray-cast lab) or ``smooth`` (:func:`smooth_image`, quick to learn).
    """
    root = Path(root)
    room = Room(length=length, seed=seed)
    traj = shuttle(n, fps, seed, length=length, speed=speed)
    rng = np.random.default_rng(seed + 1)
    t0 = 1_000_000_000_000
    with DatasetWriter(root) as w:
        for i, (ts, x, y, yaw) in enumerate(traj):
            if kind == "smooth":
                img = smooth_image(x, y, yaw, width, height, length, room.W)
            else:
                img = room.render(x, y, yaw, width, height, gain=float(rng.uniform(0.9, 1.1)),
                                  noise=noise, rng=rng)
            rel = f"images/{i:06d}.png"
            cv2.imwrite(str(root / rel), img)
            w.add(LabelRow(rel, t0 + int(ts * 1e9), float(x), float(y),
                           math.degrees(float(yaw)), "s0", i))
        t_ns = t0 + (traj[:, 0] * 1e9).astype(np.int64)
        w.write_split("time_block", time_block_split(t_ns, pattern), {"pattern": pattern})
        w.write_split("random", random_split(n, seed=seed), {"seed": seed})
        w.write_manifest({
            "camera": camera or {"mode": "sim", "eye": "left", "width": width,
                                 "height": height},
            "image": {"width": width, "height": height},
            "arm_viewing_pose": [2.9496, 0.65, -1.85, 3.25, 2.9234],
            "label_source": "ground_truth", "frames": n,
        })
    return root


def quaternion_xyzw(r: np.ndarray) -> tuple[float, float, float, float]:
    """A rotation matrix as a unit quaternion ``(qx, qy, qz, qw)`` (Shepperd's method)."""
    m = np.asarray(r, np.float64)
    tr = float(np.trace(m))
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s,
                0.25 * s)
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (m[j, i] + m[i, j]) / s
    q[k] = (m[k, i] + m[i, k]) / s
    q[3] = (m[k, j] - m[j, k]) / s
    return q[0], q[1], q[2], q[3]


#: a source world whose "up" is -y: the room frame turned +90 degrees about x
R_SRC_ROOM_UP_MINUS_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def write_tum_rgbd(root: str | Path, traj: np.ndarray, *, room: Room | None = None,
                   width: int = 64, height: int = 48, t0_s: float = 1305031102.0,
                   r_src_room: np.ndarray | None = None, depth_offset_s: float = 0.004,
                   gt_offset_s: float = 0.005, noise: float = 2.0, seed: int = 0) -> Path:
    """A TUM RGB-D sequence folder (``rgb/``, ``depth/``, ``rgb.txt``, ``depth.txt``,
    ``groundtruth.txt``) of the :class:`Room` along ``traj`` rows ``(t_s, x, y, yaw)``.

    Depth PNGs are 16-bit, metres x 5000 (TUM), stamped ``depth_offset_s`` after the colour
    frame; ground truth ``T_src_cam`` (quaternions) is stamped ``gt_offset_s`` after it, in a
    source world ``r_src_room @ room`` (default: the room frame itself, z up)."""
    root = Path(root)
    room = room or Room()
    r = np.eye(3) if r_src_room is None else np.asarray(r_src_room, np.float64)
    rng = np.random.default_rng(seed)
    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(exist_ok=True)
    rgb_l, dep_l, gt_l = ["# color images"], ["# depth maps"], ["# timestamp tx ty tz qx qy qz qw"]
    for ts, x, y, yaw in traj:
        t = t0_s + float(ts)
        img = room.render(x, y, yaw, width, height, noise=noise, rng=rng)
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), img)
        rgb_l.append(f"{t:.6f} rgb/{t:.6f}.png")
        d = room.depth(x, y, yaw, width, height)
        du = np.where(np.isfinite(d), np.clip(np.round(d * 5000.0), 0, 65535), 0)
        td = t + depth_offset_s
        cv2.imwrite(str(root / "depth" / f"{td:.6f}.png"), du.astype(np.uint16))
        dep_l.append(f"{td:.6f} depth/{td:.6f}.png")
        m = room.t_world_cam(x, y, yaw)
        rot, pos = r @ m[:3, :3], r @ m[:3, 3]
        q = quaternion_xyzw(rot)
        gt_l.append(f"{t + gt_offset_s:.6f} " + " ".join(f"{v:.9f}" for v in (*pos, *q)))
    for name, lines in (("rgb.txt", rgb_l), ("depth.txt", dep_l), ("groundtruth.txt", gt_l)):
        (root / name).write_text("\n".join(lines) + "\n")
    return root
