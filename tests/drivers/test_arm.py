"""``youbotloc.drivers.arm``: the deprecated import path still gives the same classes and
warns once, when first imported (nothing in the package imports it: ``.importlinter.toml``)."""

from __future__ import annotations

import importlib
import sys
import warnings

import pytest

from youbotloc.drivers import ethercat_arm, jointarm, tmcl_arm


def test_the_old_path_gives_the_same_classes_and_warns_once(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delitem(sys.modules, "youbotloc.drivers.arm", raising=False)
    with pytest.warns(DeprecationWarning, match="youbotloc.drivers.jointarm") as seen:
        import youbotloc.drivers.arm as old
    assert len(seen) == 1 and seen[0].filename == __file__  # points at the importing line
    assert old.JointArm is jointarm.JointArm and old.RawJoints is jointarm.RawJoints
    assert old.TmclSerialArm is tmcl_arm.TmclSerialArm and old.TmclCanArm is tmcl_arm.TmclCanArm
    assert old.EthercatArm is ethercat_arm.EthercatArm
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.import_module("youbotloc.drivers.arm")  # imported already: no second warning
