"""ROS 2 source plugins against the fake rclpy (subscription side)."""

from __future__ import annotations

import math
import sys
import time

import pytest

from tests.fakes.rclpy_fake import install
from youbotloc.clock import REMOTE, VirtualClock
from youbotloc.config import PluginSpec
from youbotloc.drivers import ros2
from youbotloc.drivers.mecanum import DEFAULT_GEOMETRY
from youbotloc.errors import DeviceTimeoutError, PluginError, UsageError
from youbotloc.registry import DeviceContext, create
from youbotloc.types import ARM_JOINTS

T0 = 1_700_000_000_123_456_789


def _make(params: dict[str, object] | None = None, ctx: DeviceContext | None = None):  # type: ignore[no-untyped-def]
    ctx = ctx or DeviceContext(clock=VirtualClock(42))
    p = {"read_timeout_s": 1.0, **(params or {})}
    return (create("base", PluginSpec("ros2", p), ctx),
            create("arm", PluginSpec("ros2", {"read_timeout_s": 1.0}), ctx), ctx)


def test_odometry_and_wheels(monkeypatch: pytest.MonkeyPatch) -> None:
    ros = install(monkeypatch)
    base, arm, _ = _make()
    with base, arm:
        assert ros.init_calls == 1 and len(ros.nodes) == 1  # one node shared by both plugins
        # the wrapper publishes LF and LB negated
        wheels = [-1.0, 2.0, -3.0, 4.0]
        ros.publish("/joint_states", ros.joint_state(T0 - 1000, list(ros2.WHEEL_JOINTS),
                                                     wheels, [-0.5, 0.5, -0.5, 0.5]))
        ros.publish("/joint_states", ros.joint_state(T0, list(ARM_JOINTS) + ["gripper"],
                                                     [0.1, 0.2, -0.3, 0.4, 0.5, 0.01]))
        assert arm.read().position_rad == pytest.approx((0.1, 0.2, -0.3, 0.4, 0.5))
        ros.publish("/odom", ros.odometry(T0, 1.5, -0.25, 2.0, 0.1, 0.2, 0.3))
        s = base.read()
        assert s.t_ns == T0 and s.clock == REMOTE and s.odometry.clock == REMOTE
        o = s.odometry
        assert (o.x, o.y, o.vx, o.vy, o.wz) == (1.5, -0.25, 0.1, 0.2, 0.3)
        assert o.yaw == pytest.approx(2.0)
        assert s.wheels.angle_rad == (1.0, 2.0, 3.0, 4.0)
        assert s.wheels.velocity_rad_s == (0.5, 0.5, 0.5, 0.5)
        assert s.wheels.ticks[1] == round(DEFAULT_GEOMETRY.rad_to_ticks(2.0))
        with pytest.raises(UsageError, match="read-only"):
            arm.command_positions([0.0] * 5)
    assert ros.shutdown_calls == 1 and ros.nodes[0].destroyed


def test_receive_stamps_and_yaw_wrap(monkeypatch: pytest.MonkeyPatch) -> None:
    ros = install(monkeypatch)
    base, _, ctx = _make({"stamp": "receive", "joint_states_topic": ""})
    with base:
        ros.publish("/odom", ros.odometry(T0, 0.0, 0.0, -3.0))
        s = base.read()
        assert s.t_ns == 42 and s.clock == ctx.clock.name
        assert s.odometry.yaw == pytest.approx(-3.0) and s.wheels.ticks == (0, 0, 0, 0)
        assert "/joint_states" not in ros.subscriptions


def test_in_order_and_malformed_dropped(monkeypatch: pytest.MonkeyPatch) -> None:
    ros = install(monkeypatch)
    base, _, _ = _make({"mode": "queue"})
    with base:
        bad = ros.odometry(T0, 0, 0, 0)
        bad.pose.pose.position = None
        for m in [ros.odometry(T0 + 1, 1, 0, 0), bad, ros.odometry(T0 + 2, 2, 0, 0)]:
            ros.publish("/odom", m)
        assert [base.read().odometry.x for _ in range(2)] == [1.0, 2.0]


def test_timeout_when_nothing_published(monkeypatch: pytest.MonkeyPatch) -> None:
    install(monkeypatch)
    base, _, _ = _make({"read_timeout_s": 0.1})
    with base, pytest.raises(DeviceTimeoutError, match="no Odometry on /odom message"):
        base.read()


def test_missing_rclpy_is_a_clear_plugin_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rclpy", None)
    base, _, _ = _make()
    with pytest.raises(PluginError, match="source /opt/ros/<distro>/setup.bash"):
        base.open()
    assert "source /opt/ros" in (ros2.Ros2Base.check_available() or "")


def test_yaw_of_quaternion() -> None:
    from types import SimpleNamespace as N
    for yaw in (0.0, 1.0, -2.5, math.pi - 1e-9):
        q = N(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        assert ros2.yaw_of(q) == pytest.approx(yaw)


def test_latest_mode(monkeypatch: pytest.MonkeyPatch) -> None:
    ros = install(monkeypatch)
    base, _, _ = _make({"joint_states_topic": ""})
    with base:
        for i in range(5):
            ros.publish("/odom", ros.odometry(T0 + i, float(i), 0, 0))
        deadline = time.monotonic() + 2
        while base.queue.received < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert base.read().odometry.x == 4.0 and base.queue.skipped == 4
