"""Procedurally generated textures for the simulated lab (BGR uint8, pure functions of an RNG).

Each wall segment gets a kind (door, shelf, poster, whiteboard, window, brick, notice board,
radiator, plain paint) on a paint colour that changes by zone along the corridor, so places
differ, while a small pool of poster designs and the doors repeat, so the task is not trivial.
"""

from __future__ import annotations

import cv2
import numpy as np

#: paint colours (BGR) of the corridor's zones, near end to far end
ZONE_PAINTS = ((186, 206, 220), (214, 200, 178), (180, 206, 188), (208, 210, 212),
               (170, 190, 214))
WALL_KINDS = ("plain", "poster", "door", "shelf", "whiteboard", "window", "brick", "notice",
              "radiator")
WALL_WEIGHTS = (0.08, 0.2, 0.15, 0.12, 0.1, 0.1, 0.08, 0.1, 0.07)


def _smooth_noise(h: int, w: int, rng: np.random.Generator, cell: int, amp: float) -> np.ndarray:
    """Low-frequency noise (float32, zero mean, about ``amp`` std) of shape (h, w)."""
    gh, gw = max(2, h // cell + 2), max(2, w // cell + 2)
    g = rng.normal(0.0, amp, (gh, gw)).astype(np.float32)
    return cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)


def _fill(h: int, w: int, color: tuple[int, ...] | np.ndarray, rng: np.random.Generator,
          grain: float = 4.0, blotch: float = 6.0) -> np.ndarray:
    base = np.empty((h, w, 3), np.float32)
    base[:] = np.asarray(color, np.float32)
    base += _smooth_noise(h, w, rng, 24, blotch)[..., None]
    base += rng.normal(0.0, grain, (h, w, 1)).astype(np.float32)
    return np.clip(base, 0, 255).astype(np.uint8)


def _rand_color(rng: np.random.Generator, lo: int = 30, hi: int = 230) -> tuple[int, int, int]:
    c = rng.integers(lo, hi, 3)
    return int(c[0]), int(c[1]), int(c[2])


def _rect(img: np.ndarray, x0: float, y0: float, x1: float, y1: float,
          color: tuple[int, ...], thickness: int = -1) -> None:
    cv2.rectangle(img, (int(x0), int(y0)), (int(x1), int(y1)), color, thickness)


def _text_lines(img: np.ndarray, x0: int, y0: int, x1: int, y1: int,
                rng: np.random.Generator, color: tuple[int, int, int], pitch: int = 7) -> None:
    """Rows of dashes that read as printed text from a distance."""
    y = y0
    while y < y1 - 2:
        x = x0
        end = x1 - int(rng.integers(0, max(1, (x1 - x0) // 3)))
        while x < end:
            wlen = int(rng.integers(3, 14))
            cv2.line(img, (x, y), (min(x + wlen, end), y), color, 1)
            x += wlen + int(rng.integers(2, 5))
        y += pitch + int(rng.integers(0, 3))


class Palette:
    """Makes textures from one RNG; holds the pool of repeated poster designs."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.posters = [self._poster_design(i) for i in range(5)]
        self.door_color = (40, 80, 130) if rng.random() < 0.5 else (70, 110, 150)

    # -- walls ------------------------------------------------------------------------------
    def wall_segment(self, tw: int, th: int, ppm: float, *, zone: float,
                     side: str) -> tuple[str, np.ndarray]:
        """A wall segment ``tw`` x ``th`` pixels; returns its kind and texture."""
        rng = self.rng
        zi = min(len(ZONE_PAINTS) - 1, max(0, int(zone * len(ZONE_PAINTS))))
        paint = np.asarray(ZONE_PAINTS[zi], float) + rng.normal(0, 6, 3)
        if side == "left":
            paint = paint * 0.93
        kind = str(rng.choice(WALL_KINDS, p=np.asarray(WALL_WEIGHTS) / sum(WALL_WEIGHTS)))
        tex = _fill(th, tw, paint, rng)
        m = ppm  # pixels per metre
        if kind == "brick":
            tex = self._brick(th, tw, m)
        # a dado stripe in some zones, at a zone-specific height
        if zi % 2 == 1 and kind != "brick":
            yy = int(th - (0.9 + 0.1 * zi) * m)
            stripe = tuple(int(c) for c in np.clip(paint * 0.6, 0, 255))
            _rect(tex, 0, yy, tw, yy + int(0.05 * m), stripe)
        # lower-wall structure the camera (0.4 m up, looking slightly down) sees most of
        low = rng.random()
        if kind in ("plain", "poster", "notice", "whiteboard") and low < 0.35:
            # wainscot: a darker lower panel with vertical joints
            top = th - int(float(rng.uniform(0.8, 1.1)) * m)
            tone = tuple(int(c) for c in np.clip(paint * float(rng.uniform(0.55, 0.8)), 0, 255))
            _rect(tex, 0, top, tw, th, tone)
            cv2.line(tex, (0, top), (tw, top), (60, 60, 60), 2)
            pitch = int(float(rng.uniform(0.3, 0.6)) * m)
            for x in range(pitch // 2, tw, pitch):
                cv2.line(tex, (x, top + 4), (x, th), tuple(int(c * 0.8) for c in tone), 1)
        elif low < 0.6:
            # a cable duct with sockets
            y = th - int(float(rng.uniform(0.2, 0.45)) * m)
            _rect(tex, 0, y, tw, y + int(0.06 * m), (205, 208, 210))
            cv2.line(tex, (0, y), (tw, y), (120, 120, 120), 1)
            for _ in range(int(rng.integers(1, 4))):
                x = int(rng.integers(0, max(1, tw - 16)))
                _rect(tex, x, y - 2, x + 14, y + int(0.06 * m) + 2, (240, 240, 240))
                _rect(tex, x + 4, y + 3, x + 6, y + 5, (40, 40, 40))
                _rect(tex, x + 8, y + 3, x + 10, y + 5, (40, 40, 40))
        draw = getattr(self, f"_draw_{kind}", None)
        if draw is not None:
            draw(tex, m, paint)
        # skirting board
        _rect(tex, 0, th - int(0.1 * m), tw, th, (60, 62, 66))
        cv2.line(tex, (0, th - int(0.1 * m)), (tw, th - int(0.1 * m)), (30, 30, 30), 1)
        return kind, tex

    def _brick(self, th: int, tw: int, m: float) -> np.ndarray:
        rng = self.rng
        mortar = (170, 175, 180)
        tex = _fill(th, tw, mortar, rng, grain=3)
        bh, bw = int(0.075 * m), int(0.23 * m)
        base = np.array([50, 70, 150], float) + rng.normal(0, 10, 3)
        for r, y in enumerate(range(0, th, bh)):
            off = (bw // 2) * (r % 2)
            for x in range(-off, tw, bw):
                c = np.clip(base + rng.normal(0, 14, 3), 0, 255)
                _rect(tex, x + 1, y + 1, x + bw - 2, y + bh - 2, tuple(int(v) for v in c))
        return tex

    def _poster_design(self, i: int) -> np.ndarray:
        rng = self.rng
        h, w = int(rng.integers(70, 100)), int(rng.integers(50, 72))
        img = _fill(h, w, _rand_color(rng, 150, 250), rng, grain=2, blotch=2)
        style = i % 3
        if style == 0:  # picture on top, text below
            _rect(img, 4, 4, w - 5, h // 2, _rand_color(rng))
            for _ in range(3):
                cv2.circle(img, (int(rng.integers(8, w - 8)), int(rng.integers(8, h // 2 - 4))),
                           int(rng.integers(4, 14)), _rand_color(rng), -1)
            _text_lines(img, 5, h // 2 + 6, w - 5, h - 4, rng, (40, 40, 40), pitch=5)
        elif style == 1:  # bold bars
            for _ in range(int(rng.integers(3, 6))):
                y = int(rng.integers(4, h - 10))
                _rect(img, 3, y, w - 3, y + int(rng.integers(3, 9)), _rand_color(rng))
            _text_lines(img, 5, 5, w - 5, h // 3, rng, (20, 20, 20), pitch=4)
        else:  # a chart
            _rect(img, 3, 3, w - 4, h - 4, (30, 30, 30), 1)
            pts = np.stack([np.linspace(6, w - 6, 8), rng.uniform(10, h - 10, 8)], 1)
            cv2.polylines(img, [pts.astype(np.int32)], False, _rand_color(rng, 0, 120), 2)
            _text_lines(img, 6, h - 20, w - 6, h - 5, rng, (60, 60, 60), pitch=4)
        return img

    def _draw_poster(self, tex: np.ndarray, m: float, paint: np.ndarray) -> None:
        rng = self.rng
        th, tw = tex.shape[:2]
        n = 1 if tw < 1.3 * m else int(rng.integers(1, 3))
        for k in range(n):
            p = self.posters[int(rng.integers(0, len(self.posters)))]
            scale = float(rng.uniform(0.7, 1.2)) * m / 110.0
            ph, pw = max(8, int(p.shape[0] * scale)), max(8, int(p.shape[1] * scale))
            if pw >= tw - 4 or ph >= th // 2:
                continue
            x = int((k + 0.5) * tw / n - pw / 2 + rng.integers(-5, 6))
            x = min(max(2, x), tw - pw - 2)
            y = int(th - float(rng.uniform(1.15, 1.6)) * m - ph / 2)
            tex[y:y + ph, x:x + pw] = cv2.resize(p, (pw, ph), interpolation=cv2.INTER_AREA)
            _rect(tex, x - 1, y - 1, x + pw, y + ph, (40, 40, 40), 1)

    def _draw_door(self, tex: np.ndarray, m: float, paint: np.ndarray) -> None:
        rng = self.rng
        th, tw = tex.shape[:2]
        dw, dh = int(0.9 * m), int(2.05 * m)
        if dw > tw - 6:
            dw = tw - 6
        x = int((tw - dw) / 2 + rng.integers(-(tw - dw) // 4 - 1, (tw - dw) // 4 + 1))
        x = min(max(3, x), tw - dw - 3)
        y = th - dh
        frame = (90, 90, 95)
        _rect(tex, x - 3, y - 4, x + dw + 3, th, frame)
        wood = np.array(self.door_color, float)
        door = _fill(dh, dw, wood, rng, grain=5, blotch=8)
        # wood grain
        for _ in range(25):
            gx = int(rng.integers(0, dw))
            cv2.line(door, (gx, 0), (gx + int(rng.integers(-6, 7)), dh),
                     tuple(int(c) for c in np.clip(wood * 0.85, 0, 255)), 1)
        if rng.random() < 0.5:  # glass panel
            _rect(door, dw // 4, int(0.15 * m), 3 * dw // 4, int(0.7 * m), (120, 110, 100))
            _rect(door, dw // 4, int(0.15 * m), 3 * dw // 4, int(0.7 * m), (50, 50, 50), 2)
        hx = dw - int(0.1 * m) if rng.random() < 0.5 else int(0.1 * m)
        _rect(door, hx - 3, int(1.0 * m), hx + 3, int(1.1 * m), (200, 200, 205))
        tex[y:th, x:x + dw] = door
        # a room-number plate beside the door
        if rng.random() < 0.7:
            px = x + dw + 8 if x + dw + 30 < tw else max(0, x - 28)
            _rect(tex, px, y + int(0.3 * m), px + 20, y + int(0.42 * m), (230, 230, 230))
            _text_lines(tex, px + 2, y + int(0.32 * m), px + 18, y + int(0.41 * m), rng,
                        (30, 30, 30), pitch=4)

    def _draw_shelf(self, tex: np.ndarray, m: float, paint: np.ndarray) -> None:
        rng = self.rng
        th, tw = tex.shape[:2]
        sh = int(float(rng.uniform(1.6, 2.1)) * m)
        x0, x1 = 4, tw - 4
        wood = _rand_color(rng, 40, 140)
        _rect(tex, x0, th - sh, x1, th, wood)
        n = int(rng.integers(4, 7))
        for k in range(n):
            yb = th - int(0.08 * m) - k * (sh // n)
            yt = yb - sh // n + 6
            x = x0 + 5
            while x < x1 - 8:
                bw = int(rng.integers(4, 12))
                bh = int(rng.integers(int(0.6 * (yb - yt)), max(int(0.6 * (yb - yt)) + 1,
                                                                yb - yt)))
                if rng.random() < 0.15:
                    x += bw * 2  # gap
                    continue
                _rect(tex, x, yb - bh, min(x + bw, x1 - 5), yb, _rand_color(rng))
                x += bw + 1
            _rect(tex, x0, yb, x1, yb + 4, tuple(int(c * 0.7) for c in wood))

    def _draw_whiteboard(self, tex: np.ndarray, m: float, paint: np.ndarray) -> None:
        rng = self.rng
        th, tw = tex.shape[:2]
        bw = min(tw - 10, int(float(rng.uniform(1.0, 1.8)) * m))
        bh = int(1.0 * m)
        x = (tw - bw) // 2
        y = th - int(1.95 * m)
        _rect(tex, x - 3, y - 3, x + bw + 3, y + bh + 3, (150, 150, 155))
        _rect(tex, x, y, x + bw, y + bh, (238, 240, 240))
        colors = [(30, 30, 30), (160, 60, 20), (20, 20, 170), (30, 120, 30)]
        for _ in range(int(rng.integers(4, 10))):
            n = int(rng.integers(3, 8))
            pts = np.stack([rng.uniform(x + 5, x + bw - 5, n), rng.uniform(y + 5, y + bh - 5, n)],
                           1).astype(np.int32)
            cv2.polylines(tex, [pts], False, colors[int(rng.integers(0, 4))], 1)
        _rect(tex, x, y + bh + 3, x + bw, y + bh + 8, (120, 120, 125))

    def _draw_window(self, tex: np.ndarray, m: float, paint: np.ndarray) -> None:
        rng = self.rng
        th, tw = tex.shape[:2]
        ww = min(tw - 12, int(float(rng.uniform(0.8, 1.5)) * m))
        wy0, wy1 = th - int(2.2 * m), th - int(0.95 * m)
        x = (tw - ww) // 2
        sky = np.linspace(235, 170, wy1 - wy0)[:, None]
        pane = np.empty((wy1 - wy0, ww, 3), np.float32)
        pane[..., 0] = sky
        pane[..., 1] = sky * 0.92
        pane[..., 2] = sky * 0.8
        # blinds
        if rng.random() < 0.6:
            pane[::6] *= 0.75
            pane[: int((wy1 - wy0) * rng.uniform(0.2, 0.6))] *= 0.8
        tex[wy0:wy1, x:x + ww] = np.clip(pane, 0, 255).astype(np.uint8)
        _rect(tex, x, wy0, x + ww, wy1, (235, 235, 235), 5)
        cv2.line(tex, (x + ww // 2, wy0), (x + ww // 2, wy1), (235, 235, 235), 4)
        _rect(tex, x - 6, wy1, x + ww + 6, wy1 + 6, (210, 210, 210))  # sill
        self._draw_radiator(tex, m, paint, x=x, width=ww)

    def _draw_radiator(self, tex: np.ndarray, m: float, paint: np.ndarray,
                       x: int | None = None, width: int | None = None) -> None:
        th, tw = tex.shape[:2]
        rw = width if width is not None else min(tw - 10, int(1.0 * m))
        rx = x if x is not None else (tw - rw) // 2
        ry0, ry1 = th - int(0.75 * m), th - int(0.2 * m)
        _rect(tex, rx, ry0, rx + rw, ry1, (225, 228, 228))
        for fx in range(rx + 3, rx + rw - 2, 6):
            cv2.line(tex, (fx, ry0 + 2), (fx, ry1 - 2), (170, 172, 175), 2)

    def _draw_notice(self, tex: np.ndarray, m: float, paint: np.ndarray) -> None:
        rng = self.rng
        th, tw = tex.shape[:2]
        bw, bh = min(tw - 10, int(1.2 * m)), int(0.9 * m)
        x, y = (tw - bw) // 2, th - int(1.9 * m)
        cork = (90, 140, 180)
        tex[y:y + bh, x:x + bw] = _fill(bh, bw, cork, rng, grain=10, blotch=5)
        _rect(tex, x, y, x + bw, y + bh, (50, 70, 90), 3)
        for _ in range(int(rng.integers(6, 14))):
            pw, ph = int(rng.integers(12, 30)), int(rng.integers(16, 34))
            px, py = int(rng.integers(x + 3, x + bw - pw - 3)), int(rng.integers(y + 3,
                                                                                  y + bh - ph - 3))
            c = _rand_color(rng, 170, 255)
            _rect(tex, px, py, px + pw, py + ph, c)
            _text_lines(tex, px + 2, py + 3, px + pw - 2, py + ph - 2, rng, (70, 70, 70), 3)

    def _draw_plain(self, tex: np.ndarray, m: float, paint: np.ndarray) -> None:
        rng = self.rng
        th, tw = tex.shape[:2]
        # light switch, socket, fire extinguisher or a clock
        what = int(rng.integers(0, 3))
        x = int(rng.integers(10, max(11, tw - 30)))
        if what == 0:
            _rect(tex, x, th - int(1.1 * m), x + 9, th - int(0.98 * m), (235, 235, 235))
            _rect(tex, x + 20, th - int(0.35 * m), x + 30, th - int(0.27 * m), (235, 235, 235))
        elif what == 1:
            cv2.ellipse(tex, (x + 8, th - int(0.45 * m)), (8, 24), 0, 0, 360, (20, 20, 190), -1)
            _rect(tex, x + 4, th - int(0.75 * m), x + 12, th - int(0.69 * m), (30, 30, 30))
        else:
            c = (x + 15, th - int(2.0 * m))
            cv2.circle(tex, c, 15, (245, 245, 245), -1)
            cv2.circle(tex, c, 15, (30, 30, 30), 2)
            cv2.line(tex, c, (c[0] + 8, c[1] - 6), (20, 20, 20), 2)
            cv2.line(tex, c, (c[0] - 2, c[1] + 11), (20, 20, 20), 1)

    # -- furniture ---------------------------------------------------------------------------
    def furniture(self, kind: str, tw: int, th: int, *, front: bool, rng: np.random.Generator,
                  top: bool = False) -> np.ndarray:
        """A face of a cabinet, crate, locker or bin."""
        base = {"cabinet": (150, 150, 145), "crate": (80, 140, 190), "locker": (120, 100, 70),
                "bin": (40, 120, 40)}[kind]
        tex = _fill(th, tw, base, rng, grain=5, blotch=5)
        if top:
            if kind == "crate":
                cv2.line(tex, (0, th // 2), (tw, th // 2), (50, 100, 150), 3)
            return tex
        if kind == "cabinet" and front:
            n = 3
            for k in range(n):
                y0 = 4 + k * (th - 8) // n
                y1 = y0 + (th - 8) // n - 4
                _rect(tex, 4, y0, tw - 4, y1, (110, 110, 105), 1)
                _rect(tex, tw // 2 - 10, y0 + 6, tw // 2 + 10, y0 + 10, (60, 60, 60))
        elif kind == "crate":
            _rect(tex, 2, 2, tw - 3, th - 3, (50, 100, 150), 2)
            cv2.line(tex, (0, th // 2), (tw, th // 2), (50, 100, 150), 3)
            if front:
                _text_lines(tex, tw // 4, th // 4, 3 * tw // 4, th // 2 - 4, rng, (20, 20, 20), 5)
        elif kind == "locker" and front:
            cv2.line(tex, (tw // 2, 2), (tw // 2, th - 2), (60, 50, 35), 2)
            for xx in (tw // 2 - 8, tw // 2 + 4):
                for yy in range(10, 40, 6):
                    cv2.line(tex, (xx, yy), (xx + 5, yy), (50, 40, 30), 2)
        elif kind == "bin":
            for yy in range(6, th, 10):
                cv2.line(tex, (0, yy), (tw, yy), (30, 90, 30), 1)
        return tex


def floor(w: int, h: int, ppm: float, rng: np.random.Generator) -> np.ndarray:
    """Linoleum tiles about 0.5 m with per-tile tone, scuffs and a tape line (w x h pixels)."""
    base = np.array([120, 128, 132], float) + rng.normal(0, 5, 3)
    tex = _fill(h, w, base, rng, grain=6, blotch=10)
    tile = max(4, int(0.5 * ppm))
    tones = rng.normal(0, 9, (h // tile + 1, w // tile + 1)).astype(np.float32)
    tone = np.kron(tones, np.ones((tile, tile), np.float32))[:h, :w]
    tex = np.clip(tex.astype(np.float32) + tone[..., None], 0, 255).astype(np.uint8)
    tex[::tile] = (tex[::tile] * 0.7).astype(np.uint8)
    tex[:, ::tile] = (tex[:, ::tile] * 0.7).astype(np.uint8)
    for _ in range(int(w * h / (ppm * ppm) * 1.5)):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        ax = (int(rng.integers(2, 10)), int(rng.integers(1, 4)))
        cv2.ellipse(tex, c, ax, float(rng.uniform(0, 180)), 0, 360,
                    tuple(int(v) for v in base * float(rng.uniform(0.55, 0.85))), -1)
    # yellow safety tape at a few places across the corridor
    for _ in range(int(rng.integers(2, 5))):
        x = int(rng.integers(0, w))
        _rect(tex, x, 0, x + int(0.05 * ppm), h, (40, 200, 230))
    return tex


def ceiling(w: int, h: int, ppm: float, rng: np.random.Generator,
            light_cols: list[float]) -> np.ndarray:
    """Suspended ceiling tiles (0.6 m grid) with bright light panels at ``light_cols``."""
    tex = _fill(h, w, (215, 218, 220), rng, grain=5, blotch=4)
    grid = max(4, int(0.6 * ppm))
    tex[::grid] = (150, 152, 155)
    tex[:, ::grid] = (150, 152, 155)
    for lc in light_cols:
        x = int(lc)
        lw, lh = int(0.6 * ppm), int(1.2 * ppm)
        y = h // 2 - lh // 2
        _rect(tex, x - lw // 2, y, x + lw // 2, y + lh, (252, 253, 255))
        for k in range(1, 4):
            cv2.line(tex, (x - lw // 2, y + k * lh // 4), (x + lw // 2, y + k * lh // 4),
                     (225, 228, 230), 1)
    # a smoke detector and some vents
    for _ in range(int(rng.integers(2, 5))):
        cv2.circle(tex, (int(rng.integers(0, w)), int(rng.integers(4, h - 4))), 5,
                   (240, 240, 240), -1)
    for _ in range(int(rng.integers(1, 4))):
        x, y = int(rng.integers(0, w - 30)), int(rng.integers(0, h - 30))
        _rect(tex, x, y, x + 30, y + 30, (180, 180, 180))
        for k in range(3, 30, 5):
            cv2.line(tex, (x + 2, y + k), (x + 28, y + k), (120, 120, 120), 1)
    return tex
