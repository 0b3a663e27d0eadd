"""The deprecated driver paths ``youbotloc.drivers.base`` and ``youbotloc.drivers.arm``: thin
re-exports for outside code (nothing in the package imports them: ``.importlinter.toml``)."""

from __future__ import annotations

import importlib
import sys
import warnings

import pytest

from youbotloc.drivers import ethercat_arm, ethercat_base, jointarm, tmcl_arm, tmcl_base, wheelbase


@pytest.mark.parametrize(("old", "hint", "same"), [
    ("youbotloc.drivers.base", "youbotloc.drivers.wheelbase", {
        "WheelBase": wheelbase.WheelBase, "RawWheels": wheelbase.RawWheels,
        "TmclSerialBase": tmcl_base.TmclSerialBase, "TmclCanBase": tmcl_base.TmclCanBase,
        "EthercatBase": ethercat_base.EthercatBase}),
    ("youbotloc.drivers.arm", "youbotloc.drivers.jointarm", {
        "JointArm": jointarm.JointArm, "RawJoints": jointarm.RawJoints,
        "TmclSerialArm": tmcl_arm.TmclSerialArm, "TmclCanArm": tmcl_arm.TmclCanArm,
        "EthercatArm": ethercat_arm.EthercatArm}),
])
def test_an_old_path_gives_the_same_classes_and_warns_once(
        monkeypatch: pytest.MonkeyPatch, old: str, hint: str, same: dict[str, object]) -> None:
    monkeypatch.delitem(sys.modules, old, raising=False)
    with pytest.warns(DeprecationWarning, match=hint) as seen:
        module = __import__(old, fromlist=["__name__"])  # as an import statement does
    assert len(seen) == 1 and seen[0].filename == __file__  # it points at the importing line
    assert {name: getattr(module, name) for name in same} == same
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.import_module(old)  # imported already: no second warning
