"""The topic table and the shipped layout: every topic the layout opens is one the views
write, each panel has its topics, and the table is consistent (frames, schemas)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from youbotloc.views.topics import BY_NAME, FRAMES, JSON_SCHEMAS, PATHS, TOPICS

LAYOUT = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "youbotloc.json"


def layout_topics(cfg: dict[str, Any]) -> dict[str, set[str]]:
    """panel id -> the topics its config names (message paths cut at their first ``.`` or
    filter ``{``)."""
    out: dict[str, set[str]] = {}
    for pid, panel in cfg.items():
        names: set[str] = set(panel.get("topics", {}))
        mode = panel.get("imageMode", {})
        names |= {mode[k] for k in ("imageTopic",) if k in mode}
        names |= set(mode.get("annotations", {}))
        for p in panel.get("paths", []):
            names.add(re.split(r"[.{]", p["value"], maxsplit=1)[0])
        for k in ("topicToRender", "topicPath"):
            if k in panel:
                names.add(re.split(r"[.{]", panel[k], maxsplit=1)[0])
        out[pid] = names
    return out


def test_the_layout_opens_only_topics_the_views_write() -> None:
    layout = json.loads(LAYOUT.read_text())
    assert {"configById", "layout", "globalVariables", "userNodes"} <= set(layout)
    panels = layout_topics(layout["configById"])
    named = set().union(*panels.values())
    assert named and named <= set(BY_NAME), named - set(BY_NAME)
    assert {"/camera/image", "/localize/matches"} <= panels["Image!camera"]
    assert {"/map/scene", "/tf", "/trail/fused", "/trail/fix", "/trail/cnn"} <= panels["3D!map"]
    assert panels["Plot!error"] == {"/eval/error"} and panels["RosOut!status"] == {"/status"}
    # every topic the views write is opened somewhere (but the raw odometry pose: its trail
    # and /tf show it), the evaluation's fallback included
    assert set(BY_NAME) - named == {"/pose/odom"}
    assert {"/pose/fallback", "/trail/fallback"} <= panels["3D!map"]
    # every panel in the tree is configured, every configured panel is in the tree
    tree = json.dumps(layout["layout"])
    assert set(re.findall(r'"(\w+![\w-]+)"', tree)) == set(layout["configById"])


def test_the_table() -> None:
    assert len(BY_NAME) == len(TOPICS)
    for t in TOPICS:
        assert t.name.startswith("/") and t.frame_id in ("", *FRAMES)
        assert t.schema.startswith("foxglove.") or t.schema in JSON_SCHEMAS
    for path in PATHS.values():
        assert f"/pose/{path}" in BY_NAME and f"/trail/{path}" in BY_NAME
    assert BY_NAME["/pose/odom"].frame_id == "odom" and BY_NAME["/pose/fused"].frame_id == "map"
