"""V4L2 device discovery from sysfs, and picking the ZED by its serial.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from tests.drivers.camera.v4l2world import LEFT_BGR, V4l2World, luma, make, take, tree
from tests.fakes.cv2_capture import (
    SAMPLE_CONF,
)
from youbotloc.drivers.camera import discovery as v4l2_discovery


def test_scan_reads_usb_ids_serial_speed_and_links(tmp_path: Path) -> None:
    sys_root, dev_root = tree(tmp_path)
    devs = v4l2_discovery.scan(sys_root, dev_root)
    assert [d.number for d in devs] == [0, 1, 2, 3, 4, 5]
    zed2 = devs[2]
    assert (zed2.vendor_id, zed2.product_id, zed2.model, zed2.serial) == (0x2B03, 0xF780,
                                                                          "ZED 2", "111")
    assert zed2.usb3 and zed2.is_capture_node and not devs[3].is_capture_node
    assert zed2.by_id == (str(dev_root / "v4l/by-id/usb-zed-index0"),)
    assert "2b03:f780" in zed2.describe() and "USB 3" in zed2.describe()
    assert devs[0].model is None and devs[0].usb3 is False
    assert devs[5].vendor_id is None and "no USB ids" in devs[5].describe()
    assert [d.number for d in v4l2_discovery.find_zeds(sys_root, dev_root)] == [2, 4]
    old_zed = v4l2_discovery.find_zed(sys_root, dev_root, serial="222")
    assert old_zed is not None and old_zed.model == "ZED"
    assert v4l2_discovery.find_zed(sys_root, dev_root, serial="999") is None
    link = dev_root / "v4l/by-id/usb-zed-index0"
    linked = v4l2_discovery.info_for_node(str(link), sys_root, dev_root)
    assert linked is not None and linked.number == 2
    assert v4l2_discovery.scan(tmp_path / "nothing", dev_root) == []


def test_serial_picks_the_zed_and_its_calibration_for_rectification(world: V4l2World) -> None:
    shutil.rmtree(world.tmp / "root")
    world.sys_root, world.dev_root = tree(world.tmp)
    world.bus.plug(str(world.dev_root / "video4"), world.dev)
    calib = world.tmp / "calib"
    calib.mkdir()
    (calib / "SN222.conf").write_text(SAMPLE_CONF)
    with world.clock.participant():
        with make(world, device=None, serial="222", calibration=str(calib),
                  rectify=True) as cam:
            (f,) = take(cam, 1)
            desc = cam.describe()
            maps = cam.rectify_maps
    assert desc["node"] == str(world.dev_root / "video4") and desc["serial"] == "222"
    assert desc["calibration"].endswith("SN222.conf") and desc["rectify"]
    assert maps is not None and maps.size == (672, 376)
    assert f.image.shape == (376, 672, 3) and luma(f.image) == LEFT_BGR
