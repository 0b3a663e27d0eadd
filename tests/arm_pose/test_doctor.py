"""``doctor`` checks for the arm, on the fake arm plugin."""

from __future__ import annotations

import pytest

from youbotloc import registry
from youbotloc.arm_pose.doctor import doctor_checks
from youbotloc.config import loads_config


@pytest.fixture(autouse=True)
def fake_plugin(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.BUILTINS["arm"], "fake", "tests.fakes.arm_modules:FakeArm")


def _status(text: str) -> dict[str, tuple[str, str]]:
    return {c.name: (c.status, c.detail) for c in doctor_checks(loads_config(text))}


def test_all_good_at_viewing_pose() -> None:
    got = _status("arm: {plugin: fake, params: {start: [2.9496, 0.65, -1.85, 3.25, 2.9234]}}\n")
    assert {k: v[0] for k, v in got.items()} == {
        "arm poses within limits": "ok", "arm (fake) readable": "ok", "arm calibrated": "ok",
        "arm motor errors": "ok", "arm at viewing pose": "ok"}


def test_uncalibrated_and_away_from_viewing() -> None:
    got = _status("arm: {plugin: fake, params: {calibrated: false}}\n")
    assert got["arm calibrated"][0] == "fail"
    assert got["arm at viewing pose"][0] == "warn"
    assert "3.1300 rad" in got["arm at viewing pose"][1]


def test_pose_outside_limits_fails() -> None:
    got = _status("arm: {plugin: fake}\narm_poses:\n  viewing: [2.9, 0.6, -1.8, 3.42, 2.9]\n")
    assert got["arm pose viewing within limits"][0] == "fail"
    assert "arm_joint_4" in got["arm pose viewing within limits"][1]


def test_unreadable_arm_fails_cleanly() -> None:
    got = _status("arm: {plugin: fake, params: {speed_rad_s: fast}}\n")
    assert got["arm (fake) readable"][0] == "fail"
    assert "speed_rad_s" in got["arm (fake) readable"][1]
