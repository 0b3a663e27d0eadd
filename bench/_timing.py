"""Timing helpers shared by the bench scripts (run them as ``python bench/NAME.py``)."""

from __future__ import annotations

import os
import statistics
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any

_TICK = os.sysconf("SC_CLK_TCK")
#: the name of threads Python did not start (library pools: onnxruntime, OpenCV, torch)
NATIVE = "native (library pools)"


def rate(fn: Callable[[], Any], seconds: float) -> float:
    """Calls of ``fn`` per second, calling it back to back for about ``seconds``."""
    n = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    return n / (time.perf_counter() - t0)


def median_ms(fn: Callable[..., Any], runs: int, warmup: int = 5) -> float:
    """Median milliseconds of one call of ``fn`` over ``runs`` calls, after ``warmup``."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts) * 1e3


def process_cpu_s() -> float:
    """CPU seconds (user + system) this process has used."""
    t = os.times()
    return t.user + t.system


def _threads() -> dict[int, tuple[str, float]]:
    """Thread id -> (Python thread name or :data:`NATIVE`, CPU seconds so far)."""
    names = {t.native_id: t.name for t in threading.enumerate()}
    out: dict[int, tuple[str, float]] = {}
    for task in Path("/proc/self/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # the thread ended meanwhile
            continue
        tid = int(task.name)
        out[tid] = (names.get(tid, NATIVE), (int(fields[11]) + int(fields[12])) / _TICK)
    return out


class ThreadCpu:
    """CPU per thread over a ``with`` block, threads that start or end inside it included
    (sampled every ``interval_s`` on a thread of its own; a thread that ends loses at most
    one interval). :meth:`cores` gives cores per thread name (several threads of one name,
    such as a library's pool, are summed)."""

    def __init__(self, interval_s: float = 0.25) -> None:
        self.interval_s = interval_s
        self._first: dict[int, float] = {}
        self._last: dict[int, tuple[str, float]] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = self._t1 = 0.0

    def _sample(self) -> None:
        for tid, (name, cpu) in _threads().items():
            if self._thread is not None and tid == self._thread.native_id:
                continue
            self._last[tid] = (name, cpu)

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._sample()

    def __enter__(self) -> ThreadCpu:
        self._first = {tid: cpu for tid, (_, cpu) in _threads().items()}
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._loop, name="bench-cpu-sampler",
                                        daemon=True)
        self._thread.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self._sample()
        self._t1 = time.monotonic()

    def cores(self) -> dict[str, float]:
        """Cores used per thread name over the block, busiest first."""
        span = max(self._t1 - self._t0, 1e-9)
        out: dict[str, float] = {}
        for tid, (name, cpu) in self._last.items():
            out[name] = out.get(name, 0.0) + (cpu - self._first.get(tid, 0.0)) / span
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))

    def line(self, min_cores: float = 0.005) -> str:
        """``name 0.52, name 0.11, ...`` (threads under ``min_cores`` left out)."""
        return ", ".join(f"{k} {v:.2f}" for k, v in self.cores().items() if v >= min_cores)
