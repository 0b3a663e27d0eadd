"""The lab scene: faces the right way, furniture off the path, varied textures, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from youbotloc.config.sim import SimConfig
from youbotloc.sim.scene import PAD, Scene, _make_scene, build_scene


@pytest.fixture(scope="module")
def scene() -> Scene:
    return build_scene(SimConfig())


def test_room_encloses_the_path(scene: Scene) -> None:
    sim = SimConfig()
    assert scene.x_range[0] < -0.4 and scene.x_range[1] > sim.path_length_m + 0.4
    assert scene.y_range == pytest.approx((-sim.room_width_m / 2, sim.room_width_m / 2))
    assert scene.contains(0.0, 0.0, 0.4) and not scene.contains(0.0, 5.0)


def test_shell_faces_point_into_the_room(scene: Scene) -> None:
    centre = np.array([np.mean(scene.x_range), 0.0, scene.height / 2])
    for q, corners, n in zip(scene.quads, scene.corners, scene.normals):
        if q.shell:
            assert np.dot(n, centre - corners.mean(axis=0)) > 0, q.name


def test_shell_is_closed(scene: Scene) -> None:
    # wall segments tile each wall; floor tiles cover the floor
    area = {"wall": 0.0, "floor": 0.0, "ceiling": 0.0}
    for q in scene.quads:
        if q.shell:
            area[q.name.split(":")[0]] += float(np.linalg.norm(np.cross(q.u, q.v)))
    lx = scene.x_range[1] - scene.x_range[0]
    ly = scene.y_range[1] - scene.y_range[0]
    assert area["floor"] == pytest.approx(lx * ly, rel=1e-2)
    assert area["ceiling"] == pytest.approx(lx * ly, rel=1e-2)
    assert area["wall"] == pytest.approx(2 * (lx + ly) * scene.height, rel=1e-6)


def test_furniture_stays_off_the_path(scene: Scene) -> None:
    sim = SimConfig()
    boxes = [q for q in scene.quads if not q.shell]
    assert boxes
    for q in boxes:
        ys = q.corners()[:, 1]
        assert np.all(np.abs(ys) >= sim.path_width_m / 2 + 0.4), q.name


def test_walls_are_varied_but_repeat(scene: Scene) -> None:
    kinds = [q.name for q in scene.quads if q.name.startswith("wall:")]
    assert len(kinds) >= 16
    assert len(set(kinds)) >= 6  # many looks...
    assert len(set(kinds)) < len(kinds)  # ...and some repeat
    # segment textures differ from one another
    means = {tuple(np.round(q.texture.reshape(-1, 3).mean(axis=0))) for q in scene.quads
             if q.name.startswith("wall:")}
    assert len(means) == len(kinds)


def test_textures_are_padded_and_uint8(scene: Scene) -> None:
    for q in scene.quads:
        assert q.texture.dtype == np.uint8 and q.texture.ndim == 3
        assert q.texture.shape[0] > 2 * PAD and q.texture.shape[1] > 2 * PAD


def test_scene_is_deterministic_per_seed() -> None:
    # built twice from scratch (not from the cache)
    a, b, c = _make_scene(SimConfig(seed=2)), _make_scene(SimConfig(seed=2)), _make_scene(
        SimConfig(seed=3))
    assert [q.name for q in a.quads] == [q.name for q in b.quads]
    for qa, qb in zip(a.quads, b.quads):
        np.testing.assert_array_equal(qa.texture, qb.texture)
        np.testing.assert_array_equal(qa.origin, qb.origin)
    assert [q.name for q in a.quads] != [q.name for q in c.quads] or any(
        not np.array_equal(qa.texture, qc.texture) for qa, qc in zip(a.quads, c.quads))


def test_small_rooms_build() -> None:
    s = build_scene(SimConfig(room_length_m=3.0, room_width_m=1.5, path_length_m=1.0,
                              path_width_m=0.0))
    assert s.quads


def test_worlds_with_the_same_plan_share_one_read_only_scene() -> None:
    a = build_scene(SimConfig(seed=9, speed_m_s=0.2))
    assert build_scene(SimConfig(seed=9, wheel_slip=0.0)) is a  # motion params do not matter
    assert build_scene(SimConfig(seed=9, room_height_m=3.0)) is not a
    with pytest.raises(ValueError):
        a.quads[0].texture[0, 0] = 0
