"""The recorded views: a run of the runtime (real map localizer, fusion, truth) written to one
MCAP file, read back with the ``mcap`` reader: every topic of the table with its schema name
and encoding, one message of each decoded by the schema stored beside it."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.views.conftest import Rig
from tests.views.mcap_io import decode, read_back
from youbotloc.config.runtime import ViewerConfig
from youbotloc.views.topics import EVALUATION_PATHS, TOPICS
from youbotloc.views.writer import McapViews

pytestmark = pytest.mark.timeout(300)


def test_a_run_recorded_has_every_topic_with_its_schema(rig: Rig, tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with McapViews(path, ViewerConfig(jpeg_rate_hz=100.0)) as views:
        summary = rig.run(views)
    assert summary.geometric_fused >= 3
    got = read_back(path)
    evaluation_only = {f"/{kind}/{p}" for p in EVALUATION_PATHS for kind in ("pose", "trail")}
    assert set(got) == {t.name for t in TOPICS} - evaluation_only
    for topic in TOPICS:
        if topic.name in evaluation_only:
            continue
        schema, channel, msg = got[topic.name][0]
        assert schema.name == topic.schema and channel.message_encoding == topic.encoding
        decoded = decode(schema.name, schema.encoding, schema.data, msg.data)
        assert decoded is not None
    # offline every message is written: one image per frame (the rate allows it), each
    # localized frame's annotations beside its image at the same time
    images = got["/camera/image"]
    assert len(images) >= summary.geometric_attempts - 1
    stamps = {m.log_time for _, _, m in images}
    assert all(m.log_time in stamps for _, _, m in got["/localize/matches"])
    # the map scene stands at the recording's start, the first frame's capture time (the
    # camera's first capture: the clock's start plus its 1 ms phase), not at 0
    first = min(m.log_time for _, _, m in images)
    assert first == 1_000_000_000_000 + 1_000_000
    assert [m.log_time for _, _, m in got["/map/scene"]] == [first]
    assert [m.log_time for _, _, m in got["/map/points"]] == [first]


def test_poses_and_errors_against_the_truth(rig: Rig, tmp_path: Path) -> None:
    """The fix poses sit on the labels; /eval/error says so, and says the CNN is BIAS_M off."""
    from tests.infer.test_runtime_maplocalizer import BIAS_M
    path = tmp_path / "run.mcap"
    with McapViews(path) as views:
        rig.run(views)
    got = read_back(path)
    errs: dict[str, list[float]] = {}
    for schema, _, msg in got["/eval/error"]:
        e = decode(schema.name, schema.encoding, schema.data, msg.data)
        errs.setdefault(e["source"], []).append(e["error_m"])
    assert np.median(errs["fix"]) < 0.02
    assert abs(np.median(errs["cnn"]) - BIAS_M) < 0.02  # the CNN's known bias, in x
    schema, _, msg = got["/trail/fused"][-1]
    trail = decode(schema.name, schema.encoding, schema.data, msg.data)
    assert trail.frame_id == "map" and 2 <= len(trail.poses) <= ViewerConfig().trail_length
    schema, _, msg = got["/tf"][-1]
    tf = decode(schema.name, schema.encoding, schema.data, msg.data)
    pairs = {(t.parent_frame_id, t.child_frame_id) for t in tf.transforms}
    assert pairs == {("map", "odom"), ("odom", "base_link"), ("base_link", "camera")}
    schema, _, msg = got["/map/points"][0]
    cloud = decode(schema.name, schema.encoding, schema.data, msg.data)
    xyz = np.frombuffer(cloud.data, np.float32).reshape(-1, 3)
    assert cloud.point_stride == 12 and len(xyz) > 100 and np.all(np.isfinite(xyz))
    schema, _, msg = got["/localize/status"][0]
    status = decode(schema.name, schema.encoding, schema.data, msg.data)
    assert status["verdict"] in ("fused", "accepted") or status["reason"] is not None
    assert math.isfinite(status["compute_ms"])


def test_a_failed_run_leaves_no_file(rig: Rig, tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"

    def fail(_: Any) -> None:
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"), McapViews(path) as views:
        rig.run(views, before=fail)
    assert not path.exists() and not list(tmp_path.iterdir())


def test_the_rate_limits_start_again_when_the_time_goes_back(tmp_path: Path) -> None:
    """An evaluation's next session (or a looping replay) may start before the last frame's
    time: its frames are not held back until the clock catches up."""
    from youbotloc.types import Frame, PoseEstimate
    path = tmp_path / "back.mcap"
    img = np.zeros((8, 8, 3), np.uint8)
    with McapViews(path, ViewerConfig(jpeg_rate_hz=5.0, trail_rate_hz=5.0)) as views:
        views.open(offline=True, t_base_cam=None)
        for t_s in (100.0, 100.1, 100.2, 40.0, 40.1, 40.3):  # 5 Hz: every 0.2 s at most
            t_ns = int(t_s * 1e9)
            views.on_frame(Frame(t_ns, "host_mono", 0, img, "file"), t_ns)
            views.on_pose(PoseEstimate(t_ns, "host_mono", t_s, 0.0, 0.0, source="cnn"))
    got = read_back(path)
    sent = [m.log_time / 1e9 for _, _, m in got["/camera/image"]]  # read in time order
    assert sent == pytest.approx([40.0, 40.3, 100.0, 100.2])
    assert [m.log_time / 1e9 for _, _, m in got["/trail/cnn"]] == pytest.approx(sent)
