"""The doctor's check of a map file."""

from __future__ import annotations

from pathlib import Path

from youbotloc.localize.errors import MapError


def check_map(path: str | Path, expect_sha256: str | None = None) -> tuple[bool, str]:
    """``(ok, one line)``: the map loads, its hash (and the pinned one) match, and what it
    holds."""
    from youbotloc.localize.localizer import MapLocalizer

    try:
        loc = MapLocalizer.open(path, expect_sha256=expect_sha256)
    except MapError as err:
        return False, str(err)
    w, h = loc.image_size
    msg = (f"{path}: {loc.keyframes} keyframes, {loc.points} points, {w}x{h}, "
           f"{loc.label_frame} frame, split {loc.split_kind}, sha256 {loc.sha256[:16]}...")
    loc.close()
    return True, msg
