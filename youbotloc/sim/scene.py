"""The simulated lab: a room of textured planar quads (walls, floor, ceiling, furniture).

World frame: x along the corridor, y to the left, z up, metres. The room spans
``x in [-margin, path_length + margin]`` and ``y in [-width/2, width/2]`` so the route's start
(the origin) lies on the path's first lane end. Every quad carries its own texture (BGR uint8,
padded by :data:`PAD` pixels of replicated border so neighbouring quads meet without seams).

A quad is ``origin + a * u + b * v`` for ``a, b in [0, 1]``: ``origin`` is the texture's top-left
corner, ``u`` runs along the texture's width and ``v`` down its height. Its front face (the side
that is drawn) is the one the normal ``v x u`` points to.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from youbotloc.config.sim import SimConfig
from youbotloc.sim import textures

#: replicated border around each texture, pixels
PAD = 2
#: texture resolution of walls and furniture, pixels per metre
WALL_PPM = 110.0
#: texture resolution of floor and ceiling, pixels per metre
FLOOR_PPM = 64.0


@dataclass(frozen=True, eq=False)
class Quad:
    """One textured rectangle of the scene.

    Attributes:
        origin: world position of the texture's top-left corner (3,).
        u: world vector along the texture's width (3,).
        v: world vector along the texture's height (3,).
        texture: padded BGR texture, shape ``(h + 2*PAD, w + 2*PAD, 3)``.
        shell: True for the room's own faces (never occlude each other from inside), False for
            furniture (drawn far to near after the shell).
        name: what it is (``"wall:door"``, ``"floor"``...), for debugging and tests.
    """

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    texture: np.ndarray
    shell: bool
    name: str

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.v, self.u)
        return n / np.linalg.norm(n)

    def corners(self) -> np.ndarray:
        """The four corners (4, 3) in drawing order (a polygon)."""
        o, u, v = self.origin, self.u, self.v
        return np.stack([o, o + u, o + u + v, o + v])

    def texture_map(self) -> np.ndarray:
        """``(4, 3)`` map from padded texture pixel ``(col, row, 1)`` to world ``(x, y, z, 1)``."""
        th = self.texture.shape[0] - 2 * PAD
        tw = self.texture.shape[1] - 2 * PAD
        du = self.u / tw
        dv = self.v / th
        m = np.zeros((4, 3))
        m[:3, 0] = du
        m[:3, 1] = dv
        m[:3, 2] = self.origin - (PAD - 0.5) * (du + dv)  # texel centres at integer coordinates
        m[3, 2] = 1.0
        return m


@dataclass(frozen=True, eq=False)
class Scene:
    """All quads of the world plus the room's bounds.

    Attributes:
        quads: shell quads first, then furniture.
        x_range: the room's extent along x (min, max).
        y_range: the room's extent along y (min, max).
        height: floor to ceiling, metres.
        light_x: x positions of the ceiling lights.
    """

    quads: tuple[Quad, ...]
    x_range: tuple[float, float]
    y_range: tuple[float, float]
    height: float
    light_x: tuple[float, ...]

    def __post_init__(self) -> None:
        for q in self.quads:
            for arr in (q.texture, q.origin, q.u, q.v):
                arr.setflags(write=False)
        corners = np.stack([q.corners() for q in self.quads])
        normals = np.stack([q.normal for q in self.quads])
        maps = np.stack([q.texture_map() for q in self.quads])
        shell = np.array([q.shell for q in self.quads])
        for name, arr in (("corners", corners), ("normals", normals), ("maps", maps),
                          ("shell_mask", shell)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    corners: np.ndarray = None  # type: ignore[assignment]  # (N, 4, 3), set in __post_init__
    normals: np.ndarray = None  # type: ignore[assignment]  # (N, 3)
    maps: np.ndarray = None  # type: ignore[assignment]  # (N, 4, 3)
    shell_mask: np.ndarray = None  # type: ignore[assignment]  # (N,)

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        """True if ``(x, y)`` lies inside the room, at least ``margin`` from every wall."""
        return (self.x_range[0] + margin <= x <= self.x_range[1] - margin
                and self.y_range[0] + margin <= y <= self.y_range[1] - margin)


def _pad(tex: np.ndarray) -> np.ndarray:
    return cv2.copyMakeBorder(tex, PAD, PAD, PAD, PAD, cv2.BORDER_REPLICATE)


def _split(length: float, rng: np.random.Generator, lo: float, hi: float) -> list[float]:
    """Random segment widths in ``[lo, hi]`` that sum to ``length``."""
    out: list[float] = []
    left = length
    while left > hi:
        w = float(rng.uniform(lo, hi))
        if left - w < lo:
            w = left - lo if left - lo <= hi else left / 2
        out.append(w)
        left -= w
    out.append(left)
    return out


def _light_gain(xs: np.ndarray, light_x: tuple[float, ...]) -> np.ndarray:
    """Brightness along x from the ceiling lights (about 0.7 between lights, 1.1 under one)."""
    g = np.full_like(xs, 0.68, dtype=np.float64)
    for lx in light_x:
        g += 0.42 * np.exp(-((xs - lx) ** 2) / (2 * 1.1 ** 2))
    return np.minimum(g, 1.15)


def _lit(tex: np.ndarray, col_gain: np.ndarray, top_boost: float = 0.12) -> np.ndarray:
    """Apply a per-column gain and a vertical gradient (brighter near the ceiling)."""
    h = tex.shape[0]
    row_gain = 1.0 + top_boost * (1.0 - np.linspace(0.0, 1.0, h))
    gain = row_gain[:, None] * col_gain[None, :]
    return np.clip(tex.astype(np.float32) * gain[..., None].astype(np.float32), 0, 255).astype(
        np.uint8)


def build_scene(sim: SimConfig) -> Scene:
    """The lab for ``sim`` (deterministic for ``sim.seed``), shared between worlds with the
    same seed and floor plan (a scene is immutable: its textures are read-only)."""
    return _build_scene(sim.seed, sim.room_length_m, sim.room_width_m, sim.room_height_m,
                        sim.path_length_m, sim.path_width_m)


@functools.lru_cache(maxsize=4)
def _build_scene(seed: int, room_length_m: float, room_width_m: float, room_height_m: float,
                 path_length_m: float, path_width_m: float) -> Scene:
    sim = SimConfig(seed=seed, room_length_m=room_length_m, room_width_m=room_width_m,
                    room_height_m=room_height_m, path_length_m=path_length_m,
                    path_width_m=path_width_m)
    return _make_scene(sim)


def _furniture(sim: SimConfig, rng: np.random.Generator,
               palette: textures.Palette) -> list[Quad]:
    """Cabinets, crates, lockers and bins against the long walls, away from the path and the
    corridor ends (drawn from ``rng`` after the walls, floor and ceiling)."""
    hw = sim.room_width_m / 2.0
    quads: list[Quad] = []
    n_boxes = int(rng.integers(4, 7))
    depth_room = hw - sim.path_width_m / 2.0 - 0.45  # free band between path and wall
    if depth_room > 0.15:
        free = np.arange(1, max(2, int(sim.path_length_m // 1.6)))
        slots = rng.choice(free, size=min(n_boxes, len(free)), replace=False)
        for k, slot in enumerate(sorted(slots)):
            kind = ["cabinet", "crate", "locker", "cabinet", "crate", "bin"][k % 6]
            bw = {"cabinet": 0.8, "crate": 0.6, "locker": 0.5, "bin": 0.4}[kind]
            bh = {"cabinet": 0.9, "crate": 0.5, "locker": 1.9, "bin": 0.6}[kind]
            bd = min(depth_room, {"cabinet": 0.45, "crate": 0.5, "locker": 0.5, "bin": 0.4}[kind])
            cx = float(slot * 1.6 + rng.uniform(-0.3, 0.3))
            side = 1 if rng.random() < 0.5 else -1
            quads += _box(cx, side * (hw - bd / 2 - 0.02), bw, bd, bh, kind, rng, palette)
    return quads


def _make_scene(sim: SimConfig) -> Scene:
    """Build the lab (see :func:`build_scene`).

    Long walls are cut into segments 0.9 to 1.9 m wide, each with its own procedurally generated
    look (doors, shelves, posters, whiteboards, windows, brick, notice boards...); a small pool
    of poster designs and the doors repeat, as in a real building. A few cabinets and crates
    stand against the walls outside the path.
    """
    rng = np.random.default_rng(np.random.SeedSequence([sim.seed, 0x5CE4E]))
    margin = max(0.3, (sim.room_length_m - sim.path_length_m) / 2.0)
    x0, x1 = -margin, sim.path_length_m + margin
    hw = sim.room_width_m / 2.0
    y0, y1 = -hw, hw
    h = sim.room_height_m
    n_lights = max(1, int(round((x1 - x0) / 2.6)))
    light_x = tuple(float(x0 + (i + 0.5) * (x1 - x0) / n_lights) for i in range(n_lights))

    quads: list[Quad] = []
    palette = textures.Palette(rng)

    def wall(p_start: np.ndarray, p_end: np.ndarray, side: str) -> None:
        """Segments of the wall from p_start to p_end (seen from inside, left to right)."""
        direction = p_end - p_start
        length = float(np.linalg.norm(direction))
        unit = direction / length
        widths = _split(length, rng, 0.9, 1.9)
        a = 0.0
        for w in widths:
            origin = p_start + unit * a + np.array([0.0, 0.0, h])
            u = unit * w
            v = np.array([0.0, 0.0, -h])
            tw, th = max(8, int(round(w * WALL_PPM))), max(8, int(round(h * WALL_PPM)))
            mid_x = origin[0] + u[0] / 2
            kind, tex = palette.wall_segment(tw, th, WALL_PPM, zone=(mid_x - x0) / (x1 - x0),
                                             side=side)
            xs = origin[0] + np.linspace(0.0, 1.0, tw) * u[0]
            tex = _lit(tex, _light_gain(xs, light_x))
            quads.append(Quad(origin, u, v, _pad(tex), True, f"wall:{kind}"))
            a += w

    # each wall runs left to right as seen from inside the room (normal v x u points inwards)
    wall(np.array([x1, y0, 0.0]), np.array([x0, y0, 0.0]), "right")
    wall(np.array([x0, y1, 0.0]), np.array([x1, y1, 0.0]), "left")
    wall(np.array([x1, y1, 0.0]), np.array([x1, y0, 0.0]), "far_end")
    wall(np.array([x0, y0, 0.0]), np.array([x0, y1, 0.0]), "near_end")

    # floor and ceiling: one texture each, cut into tiles about 2 m long (views, no copies)
    fw = int(round((x1 - x0) * FLOOR_PPM))
    fh = int(round((y1 - y0) * FLOOR_PPM))
    floor_tex = textures.floor(fw, fh, FLOOR_PPM, rng)
    floor_tex = _lit(floor_tex, _light_gain(np.linspace(x0, x1, fw), light_x), top_boost=0.0)
    ceil_tex = textures.ceiling(fw, fh, FLOOR_PPM, rng,
                                [(lx - x0) * FLOOR_PPM for lx in light_x])
    floor_pad, ceil_pad = _pad(floor_tex), _pad(ceil_tex)
    n_tiles = max(1, int(math.ceil((x1 - x0) / 2.0)))
    edges = np.linspace(0, fw, n_tiles + 1).round().astype(int)
    for i in range(n_tiles):
        c0, c1 = int(edges[i]), int(edges[i + 1])
        xa, xb = x0 + c0 / FLOOR_PPM, x0 + c1 / FLOOR_PPM
        # floor texture: columns along +x, rows along -y (top row at y1), seen from above
        fl = floor_pad[:, c0:c1 + 2 * PAD]
        quads.append(Quad(np.array([xa, y1, 0.0]), np.array([xb - xa, 0.0, 0.0]),
                          np.array([0.0, y0 - y1, 0.0]), fl, True, "floor"))
        # ceiling seen from below: columns along +x, rows along +y (top row at y0)
        ce = ceil_pad[:, c0:c1 + 2 * PAD]
        quads.append(Quad(np.array([xa, y0, h]), np.array([xb - xa, 0.0, 0.0]),
                          np.array([0.0, y1 - y0, 0.0]), ce, True, "ceiling"))

    quads += _furniture(sim, rng, palette)
    return Scene(quads=tuple(quads), x_range=(x0, x1), y_range=(y0, y1), height=h,
                 light_x=light_x)


def _box(cx: float, cy: float, w: float, d: float, h: float, kind: str,
         rng: np.random.Generator, palette: textures.Palette) -> list[Quad]:
    """Five outward-facing faces of a box standing on the floor (no bottom)."""
    hx, hy = w / 2, d / 2
    c = [np.array(p, dtype=float) for p in
         [(cx - hx, cy - hy), (cx + hx, cy - hy), (cx + hx, cy + hy), (cx - hx, cy + hy)]]
    out = []
    # sides, counter-clockwise seen from above: each face's outward normal = v x u
    for i in range(4):
        a, b = c[i], c[(i + 1) % 4]
        length = float(np.linalg.norm(b - a))
        tw, th = max(8, int(round(length * WALL_PPM))), max(8, int(round(h * WALL_PPM)))
        tex = palette.furniture(kind, tw, th, front=(i in (0, 2)), rng=rng)
        origin = np.array([a[0], a[1], h])
        out.append(Quad(origin, np.array([b[0] - a[0], b[1] - a[1], 0.0]),
                        np.array([0.0, 0.0, -h]), _pad(tex), False, f"box:{kind}"))
    tw, th = max(8, int(round(w * WALL_PPM))), max(8, int(round(d * WALL_PPM)))
    top = palette.furniture(kind, tw, th, front=False, rng=rng, top=True)
    out.append(Quad(np.array([cx - hx, cy + hy, h]), np.array([w, 0.0, 0.0]),
                    np.array([0.0, -d, 0.0]), _pad(top), False, f"box:{kind}:top"))
    return out
