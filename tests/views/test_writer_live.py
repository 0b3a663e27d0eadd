"""The live views over a real localhost socket: a client speaking the Foxglove WebSocket
protocol (``websockets``, subprotocol ``foxglove.sdk.v1``, which foxglove-sdk 0.30 serves)
subscribes to every advertised topic and decodes a message of each by the schema the server
advertised; a client that subscribes later still gets the map scene; a slow consumer never
holds up the caller."""

from __future__ import annotations

import base64
import contextlib
import json
import struct
import threading
import time
from typing import Any

import numpy as np
import pytest

from tests.views.conftest import Rig, decode
from youbotloc.config.runtime import ViewerConfig
from youbotloc.localize.api import MapGeometry
from youbotloc.types import Frame
from youbotloc.views import convert
from youbotloc.views.topics import EVALUATION_PATHS, TOPICS
from youbotloc.views.writer import LiveViewer

websockets_sync = pytest.importorskip("websockets.sync.client")

pytestmark = pytest.mark.timeout(120)

SUBPROTOCOL = "foxglove.sdk.v1"


class Client:
    """A Foxglove WebSocket client: advertised channels, subscriptions, decoded messages."""

    def __init__(self, port: int) -> None:
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(websockets_sync.connect(
            f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=5))
        self.channels: dict[int, dict[str, Any]] = {}
        self.subs: dict[int, dict[str, Any]] = {}
        self.got: dict[str, list[Any]] = {}

    def read(self, timeout: float) -> bool:
        try:
            m = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return False
        if isinstance(m, str):
            op = json.loads(m)
            if op["op"] == "advertise":
                self.channels.update({c["id"]: c for c in op["channels"]})
            return True
        assert m[0] == 0x01  # message data: subscription id, log time, payload
        sub, _t = struct.unpack_from("<IQ", m, 1)
        c = self.subs[sub]
        data = (base64.b64decode(c["schema"]) if c["schemaEncoding"] == "protobuf"
                else c["schema"].encode())
        msg = decode(c["schemaName"], c["schemaEncoding"], data, bytes(m[13:]))
        self.got.setdefault(c["topic"], []).append(msg)
        return True

    def subscribe(self, topics: set[str] | None = None) -> None:
        deadline = time.monotonic() + 5
        while len(self.channels) < len(TOPICS) and time.monotonic() < deadline:
            self.read(0.2)
        subs = [{"id": i, "channelId": cid} for i, (cid, c) in enumerate(self.channels.items())
                if topics is None or c["topic"] in topics]
        self.subs = {s["id"]: self.channels[s["channelId"]] for s in subs}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def until(self, topics: set[str], timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while not topics <= set(self.got) and time.monotonic() < deadline:
            self.read(0.1)

    def close(self) -> None:
        self._stack.close()


def wait_for(cond: Any, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.01)


def test_a_client_decodes_every_topic_of_a_live_run(rig: Rig) -> None:
    with LiveViewer(ViewerConfig(jpeg_rate_hz=50.0), port=0) as views:
        client = Client(views.port)
        try:
            client.subscribe()
            assert {c["topic"] for c in client.channels.values()} == {t.name for t in TOPICS}
            for c in client.channels.values():
                want = next(t for t in TOPICS if t.name == c["topic"])
                assert c["schemaName"] == want.schema and c["encoding"] == want.encoding
            wait_for(lambda: views.wants("/camera/image"))
            rig.run(views)
            views.close()  # what is filed is sent
            written = {t.name for t in TOPICS} - {f"/{kind}/{p}" for p in EVALUATION_PATHS
                                                  for kind in ("pose", "trail")}
            client.until(written)
            assert set(client.got) == written, views.dropped
            img = client.got["/camera/image"][-1]
            assert img.format == "jpeg" and img.data[:2] == b"\xff\xd8"
            ann = client.got["/localize/matches"][-1]
            assert ann.texts and "inliers" in ann.texts[0].text
        finally:
            client.close()


def test_a_later_client_gets_the_map_scene(rig: Rig) -> None:
    geometry = MapGeometry(np.stack([np.eye(4)] * 3), np.random.default_rng(0).random((50, 3)))
    with LiveViewer(ViewerConfig(), port=0) as views:
        views.on_map(geometry)  # before anyone connected
        for _ in range(2):  # one client after another, each subscribing late
            client = Client(views.port)
            try:
                client.subscribe({"/map/scene", "/map/points"})
                client.until({"/map/scene", "/map/points"}, timeout=5)
                scene = client.got["/map/scene"][0]
                assert len(scene.entities[0].arrows) == 3
                assert len(client.got["/map/points"][0].data) == 50 * 12
            finally:
                client.close()


def test_no_image_is_encoded_while_no_one_takes_images() -> None:
    frame = Frame(0, "host_mono", 0, np.zeros((8, 8, 3), np.uint8), "sim")
    with LiveViewer(ViewerConfig(jpeg_rate_hz=1000.0), port=0) as views:
        for i in range(20):
            views.on_frame(frame, i * 10_000_000)
        views.close()
        assert views.sent["/camera/image"] == 0 and not views.dropped


def test_a_slow_consumer_never_holds_up_the_caller(monkeypatch: pytest.MonkeyPatch) -> None:
    """The worker is stuck in the first image's encoding: every later frame only replaces the
    one waiting (newest wins, counted), and each call returns at once."""
    entered, release = threading.Event(), threading.Event()
    real = convert.jpeg_image
    seen: list[int] = []

    def slow(t_ns: int, image: np.ndarray, **kw: Any) -> Any:
        entered.set()
        release.wait(5.0)
        seen.append(t_ns)
        return real(t_ns, image, **kw)

    monkeypatch.setattr(convert, "jpeg_image", slow)
    frame = Frame(0, "host_mono", 0, np.zeros((36, 64, 3), np.uint8), "sim")
    n = 200
    with LiveViewer(ViewerConfig(jpeg_rate_hz=1000.0), port=0) as views:
        client = Client(views.port)
        try:
            client.subscribe({"/camera/image"})
            wait_for(lambda: views.wants("/camera/image"))
            views.on_frame(frame, 0)
            assert entered.wait(5.0)
            t0 = time.perf_counter()
            for i in range(1, n + 1):
                views.on_frame(frame, i * 1_000_000)  # 1 ms apart, within the 1000 Hz rate
            took = time.perf_counter() - t0
            release.set()
            views.close()
        finally:
            client.close()
    assert views.dropped["image"] == n - 1  # frames 1 .. n-1 replaced, frame n sent
    assert seen == [0, n * 1_000_000]
    assert took / n < 0.002  # each call files its work and returns
