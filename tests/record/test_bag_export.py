"""``bag export --map/--poses``: the views' topics added to the bag, read back with the ``mcap``
reader (the views' schemas beside the bag's CDR topics, which stay as they were), the errors
against the session's ground truth, and the poses file's refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.fakes.map_localizer import KEYFRAMES, POINTS
from tests.fakes.record_world import FakeWorld, record_fake
from youbotloc.cli import main
from youbotloc.errors import SessionError
from youbotloc.localize.api import MapGeometry
from youbotloc.record.bag import import_bag, list_topics
from youbotloc.record.bag_export import SessionTrack, ViewsWriter, export_session, read_poses
from youbotloc.record.session import Session
from youbotloc.types import PoseEstimate
from youbotloc.views.writer import write_track

pytest.importorskip("rosbags")
pytest.importorskip("foxglove")
mcap_io = pytest.importorskip("tests.views.mcap_io")

#: the bag's own topics and counts (tests/record/test_bag.py), unchanged by the views
BAG = {"/camera/image/compressed": 61, "/odom": 201, "/joint_states": 21, "/ground_truth": 201}
#: the CNN's poses are this far off the truth in x, the fixes this far in y
CNN_OFF_M, FIX_OFF_M = 0.1, 0.02


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record_fake(tmp_path_factory.mktemp("bagv") / "s", 2.0, world=FakeWorld())


def _views(geometry: MapGeometry) -> ViewsWriter:
    """The views writer the CLI hands the export: the views package's, bound to a map."""
    def write(path: Path, track: SessionTrack) -> dict[str, int]:
        return write_track(path, track.truth, track.poses, geometry, track.start_ns)
    return write


def _poses_file(path: Path, sess: Session, *, clock: str = "host_mono",
                shift_ns: int = 0) -> Path:
    """A ``run --jsonl`` file: a CNN pose at every 10th ground-truth sample inside the
    session's frames, CNN_OFF_M off in x, and a fix FIX_OFF_M off in y at every other one."""
    g = sess.ground_truth
    assert g is not None
    span = sess.span_ns()
    assert span is not None
    lines = []
    for i in range(0, len(g["t_ns"]), 10):
        t = int(g["t_ns"][i])
        if not span[0] <= t <= span[1]:
            continue
        x, y, yaw = float(g["x"][i]), float(g["y"][i]), float(g["yaw"][i])
        lines.append(PoseEstimate(t + shift_ns, clock, x + CNN_OFF_M, y, yaw, source="cnn"))
        if i % 20 == 0:
            lines.append(PoseEstimate(t + shift_ns, clock, x, y + FIX_OFF_M, yaw,
                                      source="geometric"))
    text = "".join(json.dumps({**p.to_dict(), "covariance": list(p.covariance)}) + "\n"
                   for p in lines)
    path.write_text(text)
    return path


def test_the_views_join_the_bag_with_their_schemas(session: Path, tmp_path: Path) -> None:
    from youbotloc.views.topics import BY_NAME
    sess = Session.open(session)
    poses = read_poses(_poses_file(tmp_path / "poses.jsonl", sess))
    out = tmp_path / "s.mcap"
    summary = export_session(session, out, poses=poses,
                             views=_views(MapGeometry(KEYFRAMES, POINTS)))
    assert {k: v for k, v in summary.messages.items() if not k.startswith("views")} == {
        "image": 61, "odom": 201, "joints": 21, "gt": 201}
    got = mcap_io.read_back(out)
    assert {t: len(got[t]) for t in BAG} == BAG
    views = set(got) - set(BAG)
    assert views == {"/map/scene", "/map/points", "/pose/truth", "/trail/truth", "/pose/cnn",
                     "/trail/cnn", "/pose/fix", "/trail/fix", "/eval/error", "/tf"}
    for name in views:  # the live view's schema, and one message decoded by it
        schema, channel, msg = got[name][0]
        assert (schema.name, channel.message_encoding) == (BY_NAME[name].schema,
                                                           BY_NAME[name].encoding)
        assert mcap_io.decode(schema.name, schema.encoding, schema.data, msg.data) is not None
    g = sess.ground_truth
    assert g is not None
    assert len(got["/pose/truth"]) == len(g["t_ns"])
    assert [t for t, _ in mcap_io.decoded(got["/map/scene"])] == [int(g["t_ns"][0])]
    errors = [e for _, e in mcap_io.decoded(got["/eval/error"])]
    cnn = [e for e in errors if e["source"] == "cnn"]
    fix = [e for e in errors if e["source"] == "fix"]
    assert len(cnn) == sum(p.source == "cnn" for p in poses) and len(fix) > 0
    assert all(e["dx_m"] == pytest.approx(CNN_OFF_M, abs=1e-9) for e in cnn)
    assert all(e["dy_m"] == pytest.approx(FIX_OFF_M, abs=1e-9) for e in fix)
    # the messages in time order, and the bag still reads as a bag
    times = [m.log_time for entries in got.values() for _, _, m in entries]
    assert min(times) >= int(g["t_ns"][0]) - 10**9
    assert {t for t, _, _ in list_topics(out)} >= set(BAG) | views
    res = import_bag(out, tmp_path / "imp", image_topic="/camera/image/compressed",
                     odom_topic="/odom", label_topic="/ground_truth", arm_q=(0.0,) * 5)
    assert (res.frames, res.odometry, res.labels) == (61, 201, 201)


def test_a_folder_bag_gets_the_views_beside_it(session: Path, tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader
    export_session(session, tmp_path / "bagdir", views=_views(MapGeometry(KEYFRAMES, POINTS)))
    got = mcap_io.read_back(tmp_path / "bagdir" / "views.mcap")
    assert {"/map/scene", "/map/points", "/pose/truth"} <= set(got)
    with AnyReader([tmp_path / "bagdir"]) as r:  # the rosbag2 folder as it was
        assert {c.topic for c in r.connections} == set(BAG)


def test_poses_that_do_not_fit_are_refused(session: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str],
                                           caplog: pytest.LogCaptureFixture,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    sess = Session.open(session)
    base = ["bag", "export", str(session), "--out"]
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"t_ns": 1, "clock": "host_mono", "x": 0, "y": 0, "yaw": 0}\n'
                   '{"t_ns": 2, "clock": "host_mono", "x": "far", "y": 0, "yaw": 0}\n')
    assert main([*base, str(tmp_path / "a.mcap"), "--poses", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{bad}:2:" in err and "'x'" in err and "\n" not in err
    other = _poses_file(tmp_path / "other.jsonl", sess, clock="remote")
    assert main([*base, str(tmp_path / "b.mcap"), "--poses", str(other)]) == 2
    assert "on the remote clock" in capsys.readouterr().err
    later = _poses_file(tmp_path / "later.jsonl", sess, shift_ns=3600 * 10**9)
    assert main([*base, str(tmp_path / "c.mcap"), "--poses", str(later)]) == 2
    assert "none of the" in capsys.readouterr().err
    # non-finite numbers and a torn last line: left out, counted
    mixed = _poses_file(tmp_path / "mixed.jsonl", sess)
    with mixed.open("a") as f:
        f.write('{"t_ns": 1000000500000, "clock": "host_mono", "x": NaN, "y": 0, "yaw": 0}\n')
        f.write('{"t_ns": 1000000600000, "clock": "host')
    assert len(read_poses(mixed)) == len(read_poses(_poses_file(tmp_path / "m2.jsonl", sess)))
    assert any("non-finite" in r.message for r in caplog.records)
    assert not any((tmp_path / n).exists() for n in ("a.mcap", "b.mcap", "c.mcap"))
    (tmp_path / "empty.jsonl").write_text("\n")
    with pytest.raises(SessionError, match="no poses"):
        read_poses(tmp_path / "empty.jsonl")
    # no SDK: one line naming the extra, before any work
    import youbotloc.views.topics as topics
    monkeypatch.setattr(topics, "sdk_problem", lambda: "the Foxglove views need foxglove-sdk, "
                        "which is not installed: pip install 'youbotloc[viewer]'")
    assert main([*base, str(tmp_path / "d.mcap"), "--poses", str(mixed)]) == 2
    err = capsys.readouterr().err.strip()
    assert "youbotloc[viewer]" in err and "\n" not in err and not (tmp_path / "d.mcap").exists()
