"""The extras check: refuse in one line naming the extra, or warn in one line and skip."""

from __future__ import annotations

import logging
import sys

import pytest

from youbotloc.errors import PluginError
from youbotloc.extras import install_hint, missing, optional, require


@pytest.fixture
def no_mcap(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "mcap", None)  # import mcap -> ImportError


def test_require_names_the_first_missing_module_and_its_extra(no_mcap: None) -> None:
    assert missing(["json", "mcap", "onnx"]) == "mcap"
    with pytest.raises(PluginError) as err:
        require(["json", "mcap"], "bag export")
    assert str(err.value) == ("bag export needs mcap, which is not installed: "
                              "pip install 'youbotloc[bag]'")
    require(["json"], "anything")  # all there: no error


def test_optional_warns_once_and_says_what_is_skipped(
        no_mcap: None, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        assert optional(["json"], "nothing") is True
        assert optional(["mcap"], "the bag") is False
    assert [r.getMessage() for r in caplog.records] == [
        "the bag skipped: mcap is not installed (pip install 'youbotloc[bag]')"]


def test_hints_for_modules_not_from_an_extra() -> None:
    assert "/opt/ros" in install_hint("rclpy.node")
    assert "install.sh" in install_hint("torch")
    assert install_hint("onnxruntime") == "pip install 'youbotloc[onnx]'"
    assert install_hint("somepkg") == "pip install somepkg"
