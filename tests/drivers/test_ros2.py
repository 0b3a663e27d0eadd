"""ROS 2 source plugins against the real rclpy: a publisher node in another process.

The tests skip only where rclpy is not installed (``tests/ros2_peer.py``); each run has its
own ROS domain with localhost-only discovery.
"""

from __future__ import annotations

import logging
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace as N
from typing import cast

import pytest

from tests.ros2_peer import T0_NS, Peer, odom_values, ros  # noqa: F401 (fixture)
from youbotloc.clock import REMOTE, VirtualClock
from youbotloc.config import PluginSpec
from youbotloc.drivers import ros2
from youbotloc.errors import ConfigError, DeviceTimeoutError, PluginError, UsageError
from youbotloc.registry import DeviceContext, create
from youbotloc.youbot.mecanum import DEFAULT_GEOMETRY

pytestmark = pytest.mark.timeout(90)


def _make(params: dict[str, object] | None = None, arm: dict[str, object] | None = None,
          ctx: DeviceContext | None = None) -> tuple[ros2.Ros2Base, ros2.Ros2Arm, DeviceContext]:
    ctx = ctx or DeviceContext(clock=VirtualClock(42))
    base = create("base", PluginSpec("ros2", {"read_timeout_s": 5.0, **(params or {})}), ctx)
    arm_ = create("arm", PluginSpec("ros2", {"read_timeout_s": 5.0, **(arm or {})}), ctx)
    return cast(ros2.Ros2Base, base), cast(ros2.Ros2Arm, arm_), ctx


def test_base_and_arm_receive_every_message_from_a_real_publisher(
        ros: dict[str, str]) -> None:  # noqa: F811
    base, arm, _ = _make({"mode": "queue"}, {"mode": "queue"})
    with base, arm:
        assert base.node is arm.node  # one node for both plugins of a context
        pub = Peer(ros, "pub", "--count", "40", "--wait-subscribers", "odom,joint_states")
        try:
            samples = [base.read() for _ in range(40)]
            joints = [arm.read() for _ in range(40)]
        finally:
            pub.stop()
        d = base.describe()
    assert [s.t_ns for s in samples] == [T0_NS + i * 10_000_000 for i in range(40)]
    for i, s in enumerate(samples):
        o = s.odometry
        assert s.clock == REMOTE and o.clock == REMOTE
        assert o.x == pytest.approx(0.01 * i) and o.y == pytest.approx(-0.02 * i)
        assert o.yaw == pytest.approx(math.remainder(0.05 * i, 2 * math.pi), abs=1e-9)
        assert (o.vx, o.vy, o.wz) == (0.1, -0.05, 0.2)
    # the wrapper publishes LF and LB negated; youbotloc gets them the right way round
    last = samples[-1].wheels
    assert last.angle_rad == (1.0, 2.0, 3.0, 4.0) and last.velocity_rad_s == (-0.5, 0.5,
                                                                              -0.5, 0.5)
    assert last.ticks[1] == round(DEFAULT_GEOMETRY.rad_to_ticks(2.0))
    assert [j.t_ns for j in joints] == [s.t_ns for s in samples]
    assert joints[7].position_rad == pytest.approx((0.107, 0.2, -0.3, 0.4, 0.5))
    assert d["received"] == 40 and d["dropped"] == 0 and d["incompatible_qos"] == 0
    with pytest.raises(UsageError, match="read-only"):
        arm.command_positions([0.0] * 5)


def test_late_start_message_loss_and_a_silent_publisher(ros: dict[str, str]) -> None:  # noqa: F811
    base, _, _ = _make({"mode": "queue", "read_timeout_s": 0.3, "joint_states_topic": ""})
    with base:
        # nobody publishes yet: a clear timeout, and the plugin keeps working afterwards
        with pytest.raises(DeviceTimeoutError, match=r"no Odometry on /odom message for 0.3 s"
                                                     r" \(is youbot_driver running"):
            base.read()
        # the publisher starts late, loses messages 5-7 and falls silent for 2 s after 20
        pub = Peer(ros, "pub", "--count", "30", "--wait-subscribers", "odom", "--skip", "5,6,7",
                   "--pause-after", "20", "--pause-s", "2.0")
        try:
            pub.wait_for("matched")
            got: list[int] = []
            timeouts = 0
            while len(got) < 27:
                try:
                    s = base.read()
                except DeviceTimeoutError:
                    timeouts += 1
                    assert timeouts < 20, f"stuck after {got}"
                    continue
                got.append(round((s.t_ns - T0_NS) / 10_000_000))
        finally:
            pub.stop()
    expect = [i for i in range(30) if i not in (5, 6, 7)]
    assert got == expect  # in order, nothing doubled, no wait on the lost ones
    assert timeouts >= 1  # the pause after message 20 was noticed, then reading resumed


def test_latest_mode_returns_the_newest_and_counts_the_skipped(
        ros: dict[str, str]) -> None:  # noqa: F811
    base, _, _ = _make({"joint_states_topic": "", "stamp": "receive"})
    with base:
        pub = Peer(ros, "pub", "--count", "10", "--rate", "200", "--wait-subscribers", "odom")
        try:
            pub.wait_for("done")
        finally:
            pub.stop()
        s = base.read()
        assert s.odometry.x == pytest.approx(odom_values(9)["x"])
        assert s.t_ns == 42 and s.clock == VirtualClock(0).name  # stamp: receive: host clock
        assert base.queue.skipped == 9 and s.wheels.ticks == (0, 0, 0, 0)


def test_qos_mismatch_is_said_not_silent(ros: dict[str, str],  # noqa: F811
                                         caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, "youbotloc.drivers.ros2")
    pub = Peer(ros, "pub", "--count", "1500", "--rate", "50", "--qos", "best_effort")
    try:
        pub.wait_for("ready")
        base, _, _ = _make({"read_timeout_s": 3.0, "joint_states_topic": ""})
        with base:
            with pytest.raises(DeviceTimeoutError) as err:
                base.read()
            assert base.describe()["incompatible_qos"] >= 1
        msg = str(err.value)
        assert "offers QoS incompatible with this reliable subscription" in msg
        assert "RELIABILITY" in msg and "set qos: best_effort here" in msg
        warned = [r.getMessage() for r in caplog.records if "incompatible" in r.getMessage()]
        assert len(warned) == 1 and warned[0] in msg
        # the fix it names works: a best-effort subscription takes the best-effort publisher
        fixed, _, _ = _make({"qos": "best_effort", "joint_states_topic": ""})
        with fixed:
            assert fixed.read().odometry.t_ns >= T0_NS
    finally:
        pub.stop()


def test_bad_qos_param_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="qos"):
        create("base", PluginSpec("ros2", {"qos": "sometimes"}), DeviceContext())


def test_missing_rclpy_is_a_clear_plugin_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rclpy", None)
    base, _, _ = _make()
    with pytest.raises(PluginError, match=r"pip install 'youbotloc\[ros2\]'.*source /opt/ros"):
        base.open()
    assert "source /opt/ros" in (ros2.Ros2Base.check_available() or "")


def test_wheels_without_their_libraries_get_the_environment_hint(
        monkeypatch: pytest.MonkeyPatch) -> None:
    err = ImportError("librcl_action.so: cannot open shared object file: No such file")
    monkeypatch.setattr(ros2, "wheels_installed", lambda: True)
    assert "LD_LIBRARY_PATH" in ros2.import_failure(err)
    assert "ros_wheels_bootstrapper" in ros2.import_failure(err)
    monkeypatch.setattr(ros2, "wheels_installed", lambda: False)
    assert ros2.import_failure(err).endswith(ros2.HINT)


def test_wheels_started_without_the_bootstrapper_say_so_in_one_line(
        ros: dict[str, str]) -> None:  # noqa: F811
    if not ros2.wheels_installed():
        pytest.skip("rclpy is not from the PyPI wheels here")
    env = {k: v for k, v in ros.items() if k != "LD_LIBRARY_PATH"}
    env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"  # as if the bootstrapper had run
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[2])
    out = subprocess.run([sys.executable, "-c", "from youbotloc.drivers.ros2 import Ros2Base; "
                          "print(Ros2Base.check_available())"], env=env, capture_output=True,
                         text=True, timeout=60, check=True).stdout
    assert out.count("\n") == 1 and "cannot open shared object file" in out
    assert ros2.WHEEL_ENV_HINT in out


def test_qos_watch_says_each_new_incompatible_peer_once(
        caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    from tests.fakes import rclpy_pub
    rclpy_pub.install(monkeypatch)  # qos_policy_name_from_kind without rclpy
    w = ros2.QosWatch("ros2 sink", "/p", "publisher", "best_effort")
    for total, change in ((1, 1), (1, 0), (2, 1)):
        w._on_incompatible(N(total_count=total, total_count_change=change, last_policy_kind=16))
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2 and w.incompatible == 2
    assert lines[0] == ("ros2 sink: a subscriber of /p requests QoS this best_effort publisher "
                        "does not offer (RELIABILITY); it receives nothing: it "
                        "requests reliable, set qos: reliable here or best-effort there")


def test_qos_events_on_humble_and_on_an_rmw_without_message_lost(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    import types
    monkeypatch.setitem(sys.modules, "rclpy.event_handler", None)  # Humble: rclpy.qos_event

    class SubscriptionEventCallbacks:  # Humble's keywords (a subset of Jazzy's)
        def __init__(self, *, deadline: object = None, incompatible_qos: object = None,
                     liveliness: object = None, message_lost: object = None) -> None:
            self.incompatible_qos, self.message_lost = incompatible_qos, message_lost

    qos_event = types.ModuleType("rclpy.qos_event")
    monkeypatch.setattr(qos_event, "SubscriptionEventCallbacks", SubscriptionEventCallbacks,
                        raising=False)
    monkeypatch.setitem(sys.modules, "rclpy.qos_event", qos_event)
    watch = ros2.QosWatch("ros2 base", "/odom", "subscription", "reliable")

    class UnsupportedEventTypeError(Exception):
        pass

    calls: list[object] = []

    def create(topic: str, event_callbacks: object = None) -> str:
        calls.append(event_callbacks)
        if getattr(event_callbacks, "message_lost", None) is not None:
            raise UnsupportedEventTypeError("message lost")
        return topic

    assert ros2._with_events(create, watch, "/odom") == "/odom"
    assert [type(c).__name__ for c in calls] == ["SubscriptionEventCallbacks"] * 2
    assert isinstance(calls[1], SubscriptionEventCallbacks)
    assert calls[1].incompatible_qos == watch._on_incompatible
    assert "no QoS events" not in caplog.text
    monkeypatch.setitem(sys.modules, "rclpy.qos_event", None)  # no events at all
    assert ros2._with_events(create, watch, "/odom") == "/odom" and calls[-1] is None
    assert "ros2 base: this RMW reports no QoS events: a QoS mismatch on /odom stays " \
           "silent" in caplog.text


def test_yaw_of_quaternion() -> None:
    for yaw in (0.0, 1.0, -2.5, math.pi - 1e-9):
        q = N(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        assert ros2.yaw_of(q) == pytest.approx(yaw)
