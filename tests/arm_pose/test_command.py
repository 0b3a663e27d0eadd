"""``youbotloc arm-pose`` end to end through the CLI, on the fake arm plugin in virtual time."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.fakes.arm_modules import FakeArm
from youbotloc import registry
from youbotloc.arm_pose import command
from youbotloc.cli import main
from youbotloc.clock import Clock, VirtualClock
from youbotloc.config import DEFAULT_POSES, load_config, loads_config
from youbotloc.errors import UsageError
from youbotloc.registry import DeviceContext

ROBOT = """\
# test robot
arm:
  plugin: fake   # the in-test arm
  params: {speed_rad_s: 1.0}
arm_poses:
  viewing: [2.9496, 0.65, -1.85, 3.25, 2.9234]   # model viewpoint
  candle: [2.9496, 1.1345, -2.5482, 1.789, 2.9234]
  rest: [0.11, 0.11, -0.12, 0.12, 0.21]
  too_far: [2.9496, 0.65, -5.2, 3.25, 2.9234]
"""


@pytest.fixture(autouse=True)
def fake_plugin(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.BUILTINS["arm"], "fake", "tests.fakes.arm_modules:FakeArm")
    FakeArm.instances.clear()
    clock = VirtualClock(10**12)
    monkeypatch.setattr(registry.DeviceContext, "for_config", classmethod(
        lambda cls, cfg, clock_=None: cls(cfg, clock)))


@pytest.fixture
def robot(tmp_path: Path) -> Path:
    p = tmp_path / "robot.yaml"
    p.write_text(ROBOT)
    return p


def test_list(robot: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-c", str(robot), "arm-pose", "list"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("viewing ")
    assert "too_far" in out and "OUT OF LIMITS: arm_joint_3" in out
    assert main(["-c", str(robot), "arm-pose", "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == ["viewing", "candle", "rest", "too_far"]
    assert [r["ok"] for r in rows] == [True, True, True, False]


def test_list_default_config_has_the_three_poses(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["arm-pose", "list", "--json"]) == 0
    assert [r["name"] for r in json.loads(capsys.readouterr().out)] == list(DEFAULT_POSES)


def test_show(robot: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-c", str(robot), "arm-pose", "show"]) == 0
    out = capsys.readouterr().out
    assert "calibrated: yes" in out and "at pose: rest" in out
    assert "camera in base_link: xyz = (" in out
    assert main(["-c", str(robot), "arm-pose", "show", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["at_pose"] == "rest" and data["distances"][0]["name"] == "rest"
    assert np.allclose(data["q_rad"], DEFAULT_POSES["rest"])
    assert len(data["camera_in_base"]["matrix"]) == 4
    assert FakeArm.instances[-1].commands == []  # show never moves the arm


def test_go_moves_and_reports_residual(robot: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-c", str(robot), "arm-pose", "go", "viewing", "--yes"]) == 0
    out = capsys.readouterr().out
    assert "move to 'viewing'" in out and "reached 'viewing'" in out and "residual" in out
    arm = FakeArm.instances[-1]
    assert np.allclose(arm.q, DEFAULT_POSES["viewing"], atol=0.02)
    assert arm.opened == 1 and arm.closed == 1


def test_go_dry_run_sends_nothing(robot: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-c", str(robot), "arm-pose", "go", "candle", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "dry run: nothing sent" in out and "arm_joint_5" in out
    assert FakeArm.instances[-1].commands == []


def test_go_out_of_limits_is_one_line_exit_2_and_no_frame(
        robot: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-c", str(robot), "arm-pose", "go", "too_far", "--yes"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("youbotloc arm-pose: error: arm_joint_3: target -5.2000 rad is below "
                          "the lower limit")
    assert FakeArm.instances[-1].commands == []


def test_go_unknown_pose(robot: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-c", str(robot), "arm-pose", "go", "nowhere", "--yes"]) == 2
    assert "no arm pose named 'nowhere'" in capsys.readouterr().err


def test_go_without_terminal_needs_yes(robot: Path, capsys: pytest.CaptureFixture[str],
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("sys.stdin.isatty", lambda: False)
    assert main(["-c", str(robot), "arm-pose", "go", "viewing"]) == 2
    assert "pass --yes" in capsys.readouterr().err
    assert FakeArm.instances[-1].commands == []


def test_go_confirmation_declined_and_accepted(robot: Path, capsys: pytest.CaptureFixture[str],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("sys.stdin.isatty", lambda: True)
    monkeypatch.setattr("builtins.input", lambda prompt: "n")
    assert main(["-c", str(robot), "arm-pose", "go", "viewing"]) == 2
    assert "cancelled by the user" in capsys.readouterr().err
    assert FakeArm.instances[-1].commands == []
    monkeypatch.setattr("builtins.input", lambda prompt: "yes")
    assert main(["-c", str(robot), "arm-pose", "go", "viewing"]) == 0
    assert FakeArm.instances[-1].commands


def test_go_speed_and_timeout_options(robot: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-c", str(robot), "arm-pose", "go", "viewing", "--yes", "--speed", "9"]) == 2
    assert "speed 9.0" in capsys.readouterr().err
    assert main(["-c", str(robot), "arm-pose", "go", "viewing", "--yes", "--timeout", "0.5"]) == 2
    assert "did not reach the target within 0.5 s" in capsys.readouterr().err
    assert FakeArm.instances[-1].stops == 1


def test_go_uncalibrated_arm(robot: Path, capsys: pytest.CaptureFixture[str]) -> None:
    robot.write_text(ROBOT.replace("{speed_rad_s: 1.0}", "{calibrated: false}"))
    assert main(["-c", str(robot), "arm-pose", "go", "viewing", "--yes"]) == 2
    assert "not calibrated" in capsys.readouterr().err
    assert FakeArm.instances[-1].commands == []


def test_go_ctrl_c_stops_the_arm(robot: Path, capsys: pytest.CaptureFixture[str],
                                 monkeypatch: pytest.MonkeyPatch) -> None:
    real_init = FakeArm.__init__

    def init(self: FakeArm, config: FakeArm.Config | None = None,
             ctx: DeviceContext | None = None, *, clock: Clock | None = None) -> None:
        real_init(self, config, ctx, clock=clock)

        def interrupt(n: int) -> None:
            if n == 4:
                raise KeyboardInterrupt

        self.on_command = interrupt

    monkeypatch.setattr(FakeArm, "__init__", init)
    assert main(["-c", str(robot), "arm-pose", "go", "viewing", "--yes"]) == 130
    err = capsys.readouterr().err
    assert "the arm was told to stop" in err and "interrupted" in err
    arm = FakeArm.instances[-1]
    assert arm.stops == 1 and len(arm.commands) == 4 and arm.closed == 1


def test_save_round_trip_keeps_comments(robot: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["-c", str(robot), "arm-pose", "save", "here"]) == 0
    assert "saved pose 'here'" in capsys.readouterr().out
    text = robot.read_text()
    assert "# the in-test arm" in text and "# model viewpoint" in text and "# test robot" in text
    assert np.allclose(load_config(robot).arm_poses["here"], DEFAULT_POSES["rest"])
    assert main(["-c", str(robot), "arm-pose", "save", "viewing"]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["-c", str(robot), "arm-pose", "save", "viewing", "--force"]) == 0
    assert "replaced pose 'viewing'" in capsys.readouterr().out
    assert np.allclose(load_config(robot).arm_poses["viewing"], DEFAULT_POSES["rest"])
    assert "# model viewpoint" in robot.read_text()


def test_save_needs_a_file(capsys: pytest.CaptureFixture[str],
                           monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = loads_config("arm: {plugin: fake}\n")
    arm = FakeArm()
    import io
    with pytest.raises(UsageError, match="--config FILE"):
        command.save(arm, cfg, "x", io.StringIO())


def test_no_action_prints_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["arm-pose"]) == 2
    assert "list" in capsys.readouterr().err


def test_against_the_simulated_arm_out_of_the_box(capsys: pytest.CaptureFixture[str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from youbotloc.registry import uses_virtual_time
    monkeypatch.undo()  # the real context: a virtual clock for the all-sim default set-up
    assert uses_virtual_time(load_config(None))
    assert main(["arm-pose", "go", "candle", "--yes"]) == 0
    out = capsys.readouterr().out
    assert "reached 'candle'" in out
    assert main(["arm-pose", "show", "--json"]) == 0  # a fresh sim starts at viewing again
    assert json.loads(capsys.readouterr().out)["at_pose"] == "viewing"
