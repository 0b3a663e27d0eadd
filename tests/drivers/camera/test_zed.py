"""ZED modes, side-by-side split, YUYV decoding and the SN<serial>.conf calibration parser."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.fakes.cv2_capture import SAMPLE_CONF as CONF
from youbotloc.drivers.camera import zed
from youbotloc.errors import ConfigError, ProtocolError

# --- modes ----------------------------------------------------------------------------------------

def test_mode_table_matches_the_reference() -> None:
    assert zed.MODES["VGA"].sbs_size == (1344, 376)
    assert zed.MODES["HD720"].sbs_size == (2560, 720)
    assert zed.MODES["HD1080"].sbs_size == (3840, 1080)
    assert zed.MODES["HD2K"].sbs_size == (4416, 1242)
    assert zed.MODES["VGA"].fps == (15, 30, 60, 100)
    assert zed.MODES["HD720"].fps == (15, 30, 60)
    assert zed.MODES["HD1080"].fps == (15, 30)
    assert zed.MODES["HD2K"].fps == (15,)
    assert zed.MODES["HD720"].yuyv_bytes() == 3_686_400
    assert zed.MODES["VGA"].yuyv_bytes() == 1_010_688
    for m in zed.MODES.values():  # the YUYV split falls on a macropixel
        assert m.eye_width % 2 == 0


@pytest.mark.parametrize("name,expected", [("vga", "VGA"), ("WVGA", "VGA"), ("hd720", "HD720"),
                                           ("HD", "HD720"), ("FHD", "HD1080"), ("2K", "HD2K")])
def test_mode_names_and_aliases(name, expected) -> None:
    assert zed.mode_by_name(name).name == expected


def test_unknown_mode_lists_the_modes() -> None:
    with pytest.raises(ValueError, match="VGA, HD2K|HD2K, HD1080, HD720, VGA"):
        zed.mode_by_name("4K")


def test_mode_lookup_by_size() -> None:
    by_sbs, by_eye = zed.mode_for_sbs_size(2560, 720), zed.mode_for_eye_size(672, 376)
    assert by_sbs is not None and by_sbs.name == "HD720"
    assert by_eye is not None and by_eye.name == "VGA"
    assert zed.mode_for_sbs_size(1280, 480) is None
    assert zed.parse_size("1280x480") == (1280, 480)
    assert zed.parse_size("VGA") is None


@given(st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), min_size=4,
               max_size=4))
def test_fourcc_round_trip(text) -> None:
    assert zed.fourcc_text(float(zed.fourcc_code(text))) == text


def test_fourcc_known_value_and_zero() -> None:
    assert zed.fourcc_code("YUYV") == 0x56595559  # 'Y' 'U' 'Y' 'V' little-endian
    assert zed.fourcc_text(0) == ""


# --- split and colour -----------------------------------------------------------------------------

def test_left_eye_is_the_left_half() -> None:
    img = np.zeros((4, 8, 3), np.uint8)
    img[:, :4] = 10
    img[:, 4:] = 200
    left, right = zed.split_sbs(img)
    assert (left == 10).all() and (right == 200).all()
    assert zed.eye_view(img, "right").shape == (4, 4, 3)
    with pytest.raises(ValueError):
        zed.eye_view(img, "middle")


def test_split_refuses_odd_widths() -> None:
    with pytest.raises(ProtocolError, match="odd width"):
        zed.split_sbs(np.zeros((2, 5, 3), np.uint8))
    with pytest.raises(ProtocolError, match="macropixel"):
        zed.split_sbs(np.zeros((2, 6, 2), np.uint8))  # eye width 3 would cut a YUYV pair


def test_yuyv_buffer_size_is_checked() -> None:
    buf = np.zeros((1, 8 * 2 * 2), np.uint8)
    assert zed.yuyv_from_buffer(buf.reshape(-1), 8, 2).shape == (2, 8, 2)
    with pytest.raises(ProtocolError, match="partial frame"):
        zed.yuyv_from_buffer(buf.reshape(-1)[:-2], 8, 2)
    with pytest.raises(ProtocolError, match="uint8"):
        zed.yuyv_from_buffer(np.zeros(32, np.uint16), 8, 2)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 6), st.integers(1, 5), st.sampled_from(["left", "right"]),
       st.integers(0, 2**31 - 1))
def test_split_before_convert_equals_convert_then_split(eye_pairs, h, eye, seed) -> None:
    """Splitting raw YUYV at byte eye_w*2 gives exactly what converting the whole frame and
    splitting it gives (the driver converts only the eye it needs)."""
    rng = np.random.default_rng(seed)
    eye_w = 2 * eye_pairs
    raw = rng.integers(0, 256, size=(h, 2 * eye_w, 2), dtype=np.uint8)
    full = cv2.cvtColor(raw, cv2.COLOR_YUV2BGR_YUYV)
    expect = full[:, :eye_w] if eye == "left" else full[:, eye_w:]
    got, right = zed.decode_eyes(raw.reshape(1, -1), width=2 * eye_w, height=h,
                                 pixel_format="YUYV", sbs=True, eye=eye, both=True)
    assert np.array_equal(got, expect)
    assert right is not None and np.array_equal(right, full[:, eye_w:])


def test_decode_bgr_mjpg_and_mono() -> None:
    img = np.zeros((8, 16, 3), np.uint8)
    img[:, 8:] = 255
    left, right = zed.decode_eyes(img, width=16, height=8, pixel_format="YUYV", sbs=True,
                                  eye="left")
    assert left.max() == 0 and right is None
    ok, jpg = cv2.imencode(".jpg", img)
    eye, _ = zed.decode_eyes(jpg.reshape(1, -1), width=16, height=8, pixel_format="MJPG",
                             sbs=True, eye="right")
    assert eye.shape == (8, 8, 3) and eye.mean() > 240
    whole, _ = zed.decode_eyes(img, width=16, height=8, pixel_format="YUYV", sbs=False,
                               eye="left")
    assert whole.shape == (8, 16, 3)
    with pytest.raises(ProtocolError, match="expected 32x8"):
        zed.decode_eyes(img, width=32, height=8, pixel_format="YUYV", sbs=True, eye="left")
    with pytest.raises(ProtocolError, match="JPEG"):
        zed.decode_eyes(np.zeros((1, 100), np.uint8), width=16, height=8, pixel_format="MJPG",
                        sbs=True, eye="left")


def test_bgr_to_yuyv_inverts_opencv() -> None:
    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.integers(0, 256, (40, 64, 3), dtype=np.uint8), (9, 9), 3)
    back = zed.yuyv_to_bgr(zed.bgr_to_yuyv(img))
    assert np.abs(back.astype(int) - img.astype(int)).mean() < 3.0


# --- calibration ----------------------------------------------------------------------------------

def test_parse_calibration_reads_every_resolution() -> None:
    cal = zed.parse_calibration(CONF, "/calib/SN28498413.conf")
    assert cal.serial == "28498413"
    assert sorted(cal.by_key) == ["2K", "HD", "VGA"]
    vga = cal.for_mode(zed.MODES["VGA"])
    assert vga.left.fx == pytest.approx(266.6)
    assert vga.right.cy == pytest.approx(188.425)
    assert vga.left.k3 == pytest.approx(-0.0115)
    assert vga.baseline_m == pytest.approx(0.119907)
    assert vga.translation_m == pytest.approx((-0.119907, 0.0421e-3, -0.3211e-3))
    assert vga.rotation_rodrigues == pytest.approx((0.0022, 0.0061, -0.0012))
    assert vga.left.matrix()[0, 2] == pytest.approx(333.475)
    r = vga.rotation()
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-9)


def test_calibration_without_the_mode_names_what_it_has() -> None:
    cal = zed.parse_calibration(CONF, "SN1.conf")
    with pytest.raises(ConfigError, match=r"HD1080.*has: 2K, HD, VGA"):
        cal.for_mode(zed.MODES["HD1080"])


@pytest.mark.parametrize("text,match", [
    ("[LEFT_CAM_VGA]\nfx=1\nfy=1\ncx=1\ncy=1\n[RIGHT_CAM_VGA]\nfx=1\nfy=1\ncx=1\ncy=1\n",
     "no \\[STEREO\\]"),
    ("[STEREO]\nBaseline=120\n", "not a ZED calibration"),
    (CONF.replace("fx=266.6", "fx=abc"), "fx = 'abc' is not a number"),
    (CONF.replace("fy=266.525\n", ""), "LEFT_CAM_VGA\\] has no 'fy'"),
    ("not an ini file", "not a ZED calibration file"),
])
def test_bad_calibration_files(text, match) -> None:
    with pytest.raises(ConfigError, match=match):
        zed.parse_calibration(text, "SN7.conf")


def test_find_calibration_file(tmp_path: Path) -> None:
    (tmp_path / "SN111.conf").write_text(CONF)
    assert zed.find_calibration_file(tmp_path, "111").name == "SN111.conf"
    assert zed.find_calibration_file(tmp_path, None).name == "SN111.conf"
    assert zed.load_calibration(tmp_path / "SN111.conf").serial == "111"
    with pytest.raises(ConfigError, match="SN222.conf.*calib.stereolabs.com"):
        zed.find_calibration_file(tmp_path, "222")
    (tmp_path / "SN333.conf").write_text(CONF)
    with pytest.raises(ConfigError, match="several"):
        zed.find_calibration_file(tmp_path, None)
    with pytest.raises(ConfigError, match="no such file"):
        zed.find_calibration_file(tmp_path / "nope", None)


def test_rectify_maps_projection_and_identity_case() -> None:
    plain = zed.Intrinsics(fx=300.0, fy=300.0, cx=336.0, cy=188.0)
    calib = zed.StereoCalibration("VGA", plain, plain, (-0.12, 0.0, 0.0), (0.0, 0.0, 0.0))
    maps = zed.rectify_maps(calib, (672, 376))
    assert maps.left[0].shape == (376, 672)
    # ideal cameras: rectification moves nothing
    ys, xs = np.mgrid[0:376:50, 0:672:50]
    assert np.allclose(maps.left[0][ys, xs], xs, atol=0.5)
    assert np.allclose(maps.left[1][ys, xs], ys, atol=0.5)
    assert maps.p_right[0, 3] / maps.p_right[0, 0] == pytest.approx(-0.12)
    img = np.full((376, 672, 3), 77, np.uint8)
    assert maps.apply(img, "left")[188, 336].tolist() == [77, 77, 77]
    with pytest.raises(ValueError):
        maps.apply(np.zeros((10, 10, 3), np.uint8), "left")


def test_rectify_maps_from_a_real_file_undistort() -> None:
    stereo = zed.parse_calibration(CONF, "SN1.conf").for_mode(zed.MODES["VGA"])
    maps = zed.rectify_maps(stereo, (672, 376))
    assert maps.p_left[0, 0] > 0
    # alpha=0 keeps only valid pixels: the rectified corner samples inside the source image
    assert 1 < maps.left[0][0, 0] < 100 and 1 < maps.left[1][0, 0] < 100
    assert maps.p_right[0, 3] / maps.p_right[0, 0] == pytest.approx(-0.1199, abs=1e-3)


def test_decode_accepts_a_two_channel_yuyv_mat() -> None:
    """Some OpenCV builds hand raw YUYV out as an (h, w, 2) Mat instead of 1 x N bytes."""
    raw = np.random.default_rng(5).integers(0, 256, (4, 16, 2), dtype=np.uint8)
    a, _ = zed.decode_eyes(raw, width=16, height=4, pixel_format="YUYV", sbs=True, eye="left")
    b, _ = zed.decode_eyes(raw.reshape(1, -1), width=16, height=4, pixel_format="YUYV",
                           sbs=True, eye="left")
    assert np.array_equal(a, b)
    with pytest.raises(ProtocolError, match="expected \\(4, 32, 2\\)"):
        zed.decode_eyes(raw, width=32, height=4, pixel_format="YUYV", sbs=True, eye="left")
