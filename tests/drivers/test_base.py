"""``youbotloc.drivers.base``: the deprecated import path still gives the same classes and
warns once, when first imported (nothing in the package imports it: ``.importlinter.toml``)."""

from __future__ import annotations

import importlib
import sys
import warnings

import pytest

from youbotloc.drivers import ethercat_base, tmcl_base, wheelbase


def test_the_old_path_gives_the_same_classes_and_warns_once(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delitem(sys.modules, "youbotloc.drivers.base", raising=False)
    with pytest.warns(DeprecationWarning, match="youbotloc.drivers.wheelbase") as seen:
        import youbotloc.drivers.base as old
    assert len(seen) == 1 and seen[0].filename == __file__  # points at the importing line
    assert old.WheelBase is wheelbase.WheelBase and old.RawWheels is wheelbase.RawWheels
    assert old.TmclSerialBase is tmcl_base.TmclSerialBase
    assert old.TmclCanBase is tmcl_base.TmclCanBase
    assert old.EthercatBase is ethercat_base.EthercatBase
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.import_module("youbotloc.drivers.base")  # imported already: no second warning
