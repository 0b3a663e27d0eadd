"""The pose guard: ok / which joint is off by how much, refuse / warn / off, periodic polls."""

from __future__ import annotations

import logging

import pytest

from tests.fakes.arm_modules import FakeArm
from youbotloc.arm_pose.guard import PoseGuard
from youbotloc.clock import VirtualClock
from youbotloc.config import loads_config
from youbotloc.config.arm import DEFAULT_POSES
from youbotloc.errors import SafetyError, UsageError

VIEW = DEFAULT_POSES["viewing"]


def test_at_pose_is_ok() -> None:
    g = PoseGuard(None, VIEW, 0.05)
    r = g.check([v + 0.01 for v in VIEW])
    assert r.ok and r.allow_publish and r.off_joints == ()
    assert r.max_error_rad == pytest.approx(0.01)


def test_off_pose_names_the_joint_and_the_error() -> None:
    g = PoseGuard(None, VIEW, 0.05, "refuse")
    q = list(VIEW)
    q[3] += 0.2
    r = g.check(q)
    assert not r.ok and not r.allow_publish
    assert r.worst_joint == 3 and r.off_joints == (3,)
    assert r.errors_rad[3] == pytest.approx(0.2)
    assert "arm_joint_4 off by +0.2000 rad" in r.message
    with pytest.raises(SafetyError, match="arm_joint_4"):
        g.enforce(r)


def test_warn_mode_allows_publishing_and_logs(caplog: pytest.LogCaptureFixture) -> None:
    g = PoseGuard(None, VIEW, 0.05, "warn")
    q = list(VIEW)
    q[0] -= 0.1
    with caplog.at_level(logging.WARNING, logger="youbotloc.arm_pose.guard"):
        r = g.check(q)
        g.check(q)  # logged once per change of state, not every check
    assert not r.ok and r.allow_publish
    assert g.enforce(r) is r
    assert len([rec for rec in caplog.records if "arm_joint_1" in rec.message]) == 1


def test_off_mode_checks_nothing() -> None:
    g = PoseGuard(None, (), 0.05, "off")
    r = g.check([9.0] * 5)
    assert r.ok and r.errors_rad == ()
    assert g.check_arm().ok


def test_uncalibrated_arm_is_not_ok() -> None:
    r = PoseGuard(None, VIEW, 0.05).check(VIEW, calibrated=False)
    assert not r.ok and "not calibrated" in r.message


def test_poll_reads_the_arm_every_interval() -> None:
    clock = VirtualClock(0)
    arm = FakeArm(FakeArm.Config(start=VIEW), clock=clock)
    cfg = loads_config("runtime: {pose_guard: {mode: refuse, tolerance_rad: 0.03, "
                       "check_interval_s: 2.0}}\n").runtime.pose_guard
    g = PoseGuard.from_config(arm, VIEW, cfg, clock)
    first = g.poll()
    assert first is not None and first.ok and first.clock == clock.name
    clock.advance(1_000_000_000)
    assert g.poll() is None
    arm.q[1] += 0.1  # someone bumps the arm (and it stays there)
    arm.target[1] = arm.q[1]
    clock.advance(1_000_000_000)
    r = g.poll()
    assert r is not None and not r.ok and r.off_joints == (1,)
    assert g.last is r


def test_bad_arguments() -> None:
    with pytest.raises(UsageError):
        PoseGuard(None, VIEW, 0.05, "sometimes")  # type: ignore[arg-type]  # on purpose
    with pytest.raises(UsageError):
        PoseGuard(None, VIEW[:3], 0.05)
    with pytest.raises(UsageError):
        PoseGuard(None, VIEW, 0.0)
    with pytest.raises(UsageError):
        PoseGuard(None, VIEW, 0.05).check([1.0, 2.0])
    with pytest.raises(UsageError):
        PoseGuard(None, VIEW, 0.05).poll()


def test_yaml_off_is_mode_off() -> None:
    cfg = loads_config("runtime: {pose_guard: {mode: off}}\n").runtime.pose_guard
    g = PoseGuard.from_config(None, VIEW, cfg)
    assert g.mode == "off" and g.check([0.0] * 5).ok
