"""External label logs: CSV, TUM, quaternions, clock mapping."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from youbotloc.dataset.labels import read_pose_csv, read_tum, yaw_from_quaternion
from youbotloc.errors import DatasetError


def test_yaw_from_quaternion() -> None:
    for yaw in (0.0, 0.5, -2.0, math.pi - 1e-6):
        q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        assert float(yaw_from_quaternion(*map(np.float64, q))) == pytest.approx(yaw)


def test_tum(tmp_path: Path) -> None:
    p = tmp_path / "traj.tum"
    yaw = math.radians(90)
    p.write_text("# timestamp tx ty tz qx qy qz qw\n"
                 f"1.5 1.0 2.0 0.3 0 0 {math.sin(yaw / 2)} {math.cos(yaw / 2)}\n"
                 "2.25 1.5 2.5 0.3 0 0 0 1\n")
    t, x, y, yw = read_tum(p)
    assert t.tolist() == [1_500_000_000, 2_250_000_000]
    assert x.tolist() == [1.0, 1.5] and y.tolist() == [2.0, 2.5]
    assert yw[0] == pytest.approx(yaw) and yw[1] == 0.0


def test_tum_bad_line(tmp_path: Path) -> None:
    p = tmp_path / "t.txt"
    p.write_text("1 2 3\n")
    with pytest.raises(DatasetError, match=r"t\.txt:1"):
        read_tum(p)


def test_csv_variants(tmp_path: Path) -> None:
    p = tmp_path / "a.csv"
    p.write_text("t_ns,x,y,yaw\n1000,1,2,0.5\n2000,3,4,-0.5\n")
    t, x, _, yaw = read_pose_csv(p)
    assert t.tolist() == [1000, 2000] and x.tolist() == [1, 3] and yaw.tolist() == [0.5, -0.5]
    p.write_text("time,x,y,yaw_deg\n1.5,0,0,90\n")
    t, _, _, yaw = read_pose_csv(p)
    assert t.tolist() == [1_500_000_000] and yaw[0] == pytest.approx(math.pi / 2)
    # rostopic echo -p style: %time in ns, dotted field names, quaternion
    p.write_text("%time,field.pose.pose.position.x,field.pose.pose.position.y,"
                 "field.pose.pose.orientation.x,field.pose.pose.orientation.y,"
                 "field.pose.pose.orientation.z,field.pose.pose.orientation.w\n"
                 "1600000000000000000,1,2,0,0,0,1\n")
    t, x, y, yaw = read_pose_csv(p)
    assert t.tolist() == [1_600_000_000_000_000_000] and (x[0], y[0], yaw[0]) == (1, 2, 0)


def test_csv_missing_columns(tmp_path: Path) -> None:
    p = tmp_path / "a.csv"
    p.write_text("t_ns,x\n1,2\n")
    with pytest.raises(DatasetError, match="time column"):
        read_pose_csv(p)
    p.write_text("t_ns,x,y\n1,2,3\n")
    with pytest.raises(DatasetError, match="yaw"):
        read_pose_csv(p)
