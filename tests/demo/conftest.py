"""One ``youbotloc demo --quick`` for every test that needs its output (it takes a minute)."""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from youbotloc.cli import main
from youbotloc.demo import DemoReport


@dataclass(frozen=True)
class QuickDemo:
    """A quick demo run as a user runs it: ``youbotloc demo --quick`` in ``cwd``, writing to
    the default ``./demo-output``."""

    cwd: Path
    text: str               # what it printed on stdout
    report: DemoReport      # what run_demo returned (the effective config with it)

    @property
    def out(self) -> Path:
        return self.cwd / "demo-output"


@pytest.fixture(scope="session")
def quick_demo(tmp_path_factory: pytest.TempPathFactory) -> QuickDemo:
    import youbotloc.demo

    cwd = tmp_path_factory.mktemp("demo-cwd")
    reports: list[DemoReport] = []
    real = youbotloc.demo.run_demo

    def keep(*args: Any, **kwargs: Any) -> DemoReport:
        reports.append(real(*args, **kwargs))
        return reports[-1]

    buf = io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(cwd)
        mp.setattr(youbotloc.demo, "run_demo", keep)  # the CLI imports it when it runs
        with contextlib.redirect_stdout(buf):
            assert main(["demo", "--quick"]) == 0
    return QuickDemo(cwd, buf.getvalue(), reports[0])
