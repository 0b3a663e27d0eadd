"""The bad inputs of the probe round, built as real files, with what each command must do.

One list of cases serves two runners: ``tests/cli/test_bad_inputs.py`` runs each through
:func:`youbotloc.cli.main` in the test process (fast), and ``bench/probe_inputs.py`` runs each
as a real ``python -m youbotloc`` process with a time limit (a hang is a failure), then prints
the table that docs/faults.md keeps. Every case names the command line, the exit status it
must end with, what its one line (or its output, when the input is handled rather than
refused) must say, and the paths that must not exist afterwards (nothing half-written).

The forgers of map files (:func:`rewrite_members`, :func:`resave_header`...) are shared with
``tests/localize/test_mapfile.py``.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import struct
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "sim.yaml"


@dataclass(frozen=True)
class Case:
    """One bad input and what the command must do with it.

    Attributes:
        name: short id (the probe table's first column).
        group: the row of docs/faults.md it belongs to.
        argv: the command line after ``youbotloc``.
        rc: the exit status: 2 refused (one ``youbotloc CMD: error: ...`` line), 0 handled.
        expect: text the error line (rc 2) or the output (rc 0) must hold.
        absent: paths that must not exist afterwards.
        check: an extra check after the run: ``None`` when fine, else what is wrong.
        owner: who makes the command pass, when it is not this change (``lead``: the map
            builder and localizer switch to :func:`youbotloc.images.read_image`).
    """

    name: str
    group: str
    argv: list[str]
    rc: int = 2
    expect: str = ""
    absent: tuple[Path, ...] = ()
    check: Callable[[], str | None] | None = None
    owner: str = ""


# -- files ------------------------------------------------------------------------------------

def png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def png_bomb(width: int = 60000, height: int = 60000) -> bytes:
    """A tiny PNG whose header declares ``width`` x ``height`` RGB pixels (and no data)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr)
            + png_chunk(b"IDAT", zlib.compress(b"")) + png_chunk(b"IEND", b""))


def big_grey_png(path: Path, side: int) -> None:
    """A valid, all-black ``side`` x ``side`` grey PNG, written in chunks (a few MB on disk,
    ``side**2`` bytes when decoded)."""
    row = b"\0" * (side + 1)  # filter byte + pixels
    comp = zlib.compressobj(9)
    body = bytearray()
    for _ in range(side):
        body += comp.compress(row)
    body += comp.flush()
    ihdr = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr)
                     + png_chunk(b"IDAT", bytes(body)) + png_chunk(b"IEND", b""))


def write_frames(folder: Path, n: int, size: tuple[int, int] = (64, 48), *,
                 first_size: tuple[int, int] | None = None, start: int = 0,
                 fmt: str = "png") -> list[Path]:
    """``n`` frames named ``000000.png``..., each a different grey gradient."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(n):
        w, h = first_size if (i == 0 and first_size) else size
        img = np.zeros((h, w, 3), np.uint8)
        img[:] = (np.arange(w, dtype=np.uint16)[None, :, None] * 3 + i * 7) % 256
        p = folder / f"{start + i:06d}.{fmt}"
        cv2.imwrite(str(p), img)
        out.append(p)
    return out


def write_poses_csv(path: Path, n: int, *, fps: float = 5.0, bom: bool = False,
                    t_ns: list[int] | None = None) -> Path:
    """A planar pose log ``t_ns,x,y,yaw`` for frames timed ``i / fps`` (name order)."""
    lines = ["t_ns,x,y,yaw"]
    for i in range(n):
        t = t_ns[i] if t_ns is not None else int(round(i / fps * 1e9))
        lines.append(f"{t},{0.1 * i:.3f},0.5,0.0")
    text = "\n".join(lines) + "\n"
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode())
    return path


# -- map files --------------------------------------------------------------------------------

def npy_bytes(a: np.ndarray) -> bytes:
    b = io.BytesIO()
    np.save(b, a, allow_pickle=True)
    return b.getvalue()


def rewrite_members(path: Path, change: dict[str, bytes], *,
                    compression: int = zipfile.ZIP_STORED) -> None:
    """Rewrite a map archive with some members replaced (bytes as given)."""
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    members.update(change)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=compression) as z:
        for n, b in members.items():
            z.writestr(n, b)
    path.write_bytes(buf.getvalue())


def resave_header(path: Path, change: dict[str, Any], *, rehash: bool = True) -> None:
    """Rewrite a map's header with ``change`` applied (with ``rehash``, and a content hash
    that fits it, as a careful forger would), the arrays' bytes as they are."""
    from youbotloc.localize.mapfile import content_hash, load_map
    arrays, meta, _ = load_map(path)
    meta.update(change)
    if rehash:
        meta["content_sha256"] = content_hash(arrays, meta)
    rewrite_members(path, {"meta.npy": npy_bytes(np.frombuffer(json.dumps(meta).encode(),
                                                               np.uint8))})


def raw_header(path: Path, text: bytes) -> None:
    """Replace a map's header with ``text`` as its UTF-8 bytes (no hash fixed)."""
    rewrite_members(path, {"meta.npy": npy_bytes(np.frombuffer(text, np.uint8))})


def member_declaring(shape: tuple[int, ...]) -> bytes:
    """A ``.npy`` member whose header declares ``shape`` float32 but holds 64 bytes."""
    hdr = io.BytesIO()
    np.lib.format.write_array_header_1_0(hdr, {"descr": "<f4", "fortran_order": False,
                                               "shape": shape})
    return hdr.getvalue() + b"\0" * 64


def zip_bomb(path: Path, inflated_bytes: int) -> None:
    """Replace the ``xyz`` member with a deflated one of ``inflated_bytes`` zeros (a few
    hundred KB on disk per 256 MB inflated)."""
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist() if n != "xyz.npy"}
    with zipfile.ZipFile(path, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)
        z.compression = zipfile.ZIP_DEFLATED
        with z.open("xyz.npy", "w", force_zip64=True) as f:
            f.write(member_declaring((inflated_bytes // 12, 3))[:-64])
            chunk = b"\0" * (1 << 24)
            left = inflated_bytes
            while left > 0:
                f.write(chunk[:min(left, len(chunk))])
                left -= len(chunk)


def synth_map(path: Path) -> Path:
    """A small valid map (one keyframe of 300 points), as the map tests make it."""
    from tests.localize import synth
    rng = np.random.default_rng(0)
    pts = synth.random_points(rng, 300, (0.0, 0.0))
    synth.write_map(path, [(synth.camera(0.0, 0.0, 0.0), pts, synth.descriptors(rng, 300), 0)],
                    rows=[0, 1, 2, 5])
    return path


def _forged_maps(ws: Path, model: Path | None, bomb_bytes: int) -> list[Case]:
    d = ws / "maps"
    d.mkdir()
    good = synth_map(d / "good.npz")
    cases: list[Case] = []

    def case(name: str, forge: Callable[[Path], None], expect: str) -> None:
        p = d / f"{name}.npz"
        shutil.copyfile(good, p)
        forge(p)
        cases.append(Case(f"map-{name}", "map header", ["map", "info", str(p)], expect=expect))

    def intrinsics(fx: float) -> Callable[[Path], None]:
        return lambda p: resave_header(p, {"intrinsics": {"fx": fx, "fy": 500.0, "cx": 32.0,
                                                          "cy": 24.0}})

    case("fx-nan", lambda p: _nan_fx(p), "non-finite")
    case("fx-zero", intrinsics(0.0), "focal lengths")
    case("fx-negative", intrinsics(-500.0), "focal lengths")
    case("plain-npy", lambda p: np.save(open(p, "wb"), np.zeros(10)), "plain .npy")
    case("raw-bytes-meta", lambda p: rewrite_members(p, {"meta.npy": b'{"format": 1}'}),
         "not a numpy array")
    case("kf-global-width", _narrow_retrieval, "'kf_global' is 100 wide")
    case("image-size-text", lambda p: resave_header(p, {"image_size": "640x480"}),
         "image_size")
    case("label-frame", lambda p: resave_header(p, {"label_frame": 3}), "label_frame")
    case("rows-emptied", lambda p: resave_header(p, {"rows": []}, rehash=False),
         "does not match its hash")
    case("rows-emptied-rehashed", lambda p: resave_header(p, {"rows": []}),
         "not among its rows")
    case("nested-100000", lambda p: raw_header(p, b"[" * 100_000 + b"]" * 100_000),
         "nested too deep")
    case("member-1e11-rows", lambda p: rewrite_members(p, {"xyz.npy": member_declaring(
        (10**11, 3))}), "'xyz'")
    case("zip-bomb", lambda p: zip_bomb(p, bomb_bytes), "compressed")
    case("version-1", lambda p: resave_header(p, {"version": 1}, rehash=False),
         "rebuild it")
    fifo = d / "fifo.npz"
    os.mkfifo(fifo)
    cases.append(Case("map-fifo", "special files", ["map", "info", str(fifo)],
                      expect="FIFO"))
    cases.append(Case("map-dev-zero", "special files", ["map", "info", "/dev/zero"],
                      expect="device"))
    cfg = ws / "fifo-map.yaml"
    cfg.write_text(f"runtime:\n  localizer:\n    enabled: true\n    map: {fifo}\n")
    cases.append(Case("doctor-fifo-map", "special files", ["-c", str(cfg), "doctor"], rc=1,
                      expect="FIFO"))
    if model is not None:  # the map is opened after the model
        cases.append(Case("run-fifo-map", "special files",
                          ["run", "--seconds", "1", "--no-sinks", "--no-fusion", "--map",
                           str(fifo), "--model", str(model)], expect="FIFO"))
    return cases


def _nan_fx(p: Path) -> None:
    from youbotloc.localize.mapfile import load_map
    _, meta, _ = load_map(p)
    meta["intrinsics"]["fx"] = float("nan")
    raw_header(p, json.dumps(meta).encode())


def _narrow_retrieval(p: Path) -> None:
    from youbotloc.localize.mapfile import load_map, save_map
    arrays, meta, _ = load_map(p)
    arrays["kf_global"] = arrays["kf_global"][:, :100].copy()
    save_map(p, arrays, {k: v for k, v in meta.items() if k not in ("arrays", "content_sha256")})


# -- the workspace ----------------------------------------------------------------------------

def _dataset_with_frame(ws: Path, name: str, frame: bytes) -> Path:
    """A small dataset (``write_dataset``) whose row 3 frame is replaced by ``frame``."""
    from tests.fakes.pose_images import write_dataset
    root = write_dataset(ws / name, n=40, width=64, height=48, fps=5.0, speed=1.0,
                         pattern="train:3s,skip:1s,select:2s,skip:1s,test:2s,skip:1s",
                         kind="smooth")
    (root / "images" / "000003.png").write_bytes(frame)
    m = json.loads((root / "manifest.json").read_text())
    m["intrinsics"] = {"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5}  # what a map needs
    (root / "manifest.json").write_text(json.dumps(m))
    from youbotloc.dataset.format import Dataset
    from youbotloc.geometry import planar_to_matrix
    lab = Dataset.open(root).labels
    cam = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0.6], [0, 0, 0, 1]], float)
    rows = ["depth,right,pose"]
    for x, y, yaw in zip(lab["x_m"], lab["y_m"], lab["yaw_deg"]):
        t = planar_to_matrix(float(x), float(y), float(np.radians(yaw))) @ cam
        rows.append(",," + " ".join(f"{v:.9g}" for v in t[:3].reshape(-1)))
    (root / "geometry.csv").write_text("\n".join(rows) + "\n")
    return root


def _no_links(root: Path) -> Callable[[], str | None]:
    def check() -> str | None:
        links = [p for p in (root / "images").iterdir() if p.is_symlink()]
        if links:
            return f"{len(links)} frames stored as symbolic links"
        from youbotloc.dataset.format import Dataset
        ds = Dataset.open(root)
        for i in range(len(ds)):
            if not ds.image_path(i).is_file():
                return f"row {i}: {ds.image_path(i)} does not resolve"
        return None
    return check


def _session_with_truncated_jpeg(ws: Path) -> Path:
    from tests.fakes.record_world import record_fake
    sess = Path(str(record_fake(ws / "sess", 2.0)))
    frames = sorted((sess / "frames").iterdir())
    victim = frames[len(frames) // 2]
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) * 2 // 3])
    return sess


def _tum_with(ws: Path, name: str, *, gt_time: str | None = None,
              rgb_time: str | None = None) -> Path:
    root = ws / name
    write_frames(root / "rgb", 6)
    rgb = [f"{1305031102 + i * 0.2:.6f} rgb/{i:06d}.png" for i in range(6)]
    gt = [f"{1305031102 + i * 0.2:.6f} {0.1 * i} 0 0 0 0 0 1" for i in range(6)]
    if rgb_time:
        rgb[2] = f"{rgb_time} rgb/000002.png"
    if gt_time:
        gt[2] = f"{gt_time} 0.2 0 0 0 0 0 1"
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return root


#: the rows of docs/faults.md's "Bad inputs" section, in order
GROUPS = ("numeric flags", "truncated frames", "output paths", "symbolic links", "map header",
          "memory bombs", "special files", "timestamps", "near-empty imports")


def build_cases(ws: Path, *, ro_dir: Path | None = None, model: Path | None = None,
                big: bool = False, bomb_bytes: int = 64 << 20) -> list[Case]:
    """Make every bad input under ``ws`` and return the cases. ``ro_dir``: a folder nobody
    can write to (the output cases need one); ``model``: a trained model (the cases that
    must reach the map after the model); ``big``: also the 16000 x 16000 PNGs (seconds to
    write); ``bomb_bytes``: what the zip bomb inflates to."""
    ws.mkdir(parents=True, exist_ok=True)
    out = ws / "out"
    frames = ws / "frames"
    write_frames(frames, 40)
    poses = write_poses_csv(ws / "poses.csv", 40)
    imp = ["dataset", "import", str(frames), "--poses", str(poses), "--fps", "5",
           "--no-plot"]
    cases: list[Case] = []

    def c(name: str, group: str, argv: list[str], **kw: Any) -> None:
        cases.append(Case(name, group, argv, **kw))

    # numbers on the command line: every numeric flag refuses non-finite and absurd values
    num = "numeric flags"
    c("run-seconds-nan", num, ["run", "--seconds", "nan"], expect="--seconds")
    c("run-seconds-inf", num, ["run", "--seconds", "inf"], expect="--seconds")
    c("run-seconds-negative", num, ["run", "--seconds", "-1"], expect="--seconds")
    c("run-threads-huge", num, ["run", "--threads", "100000"], expect="--threads")
    c("run-udp-port", num, ["run", "--udp", "127.0.0.1:70000"], expect="port")
    c("record-duration-nan", num, ["-c", str(EXAMPLE), "record", "--out", str(out / "s1"),
                                   "--duration", "nan", "--quiet"], absent=(out / "s1",))
    c("record-quality-0", num, ["record", "--out", str(out / "s2"), "--quality", "0"],
      absent=(out / "s2",))
    c("import-fps-1e-300", num, [*imp[:-3], "--fps", "1e-300", "--out", str(out / "d1")],
      expect="--fps", absent=(out / "d1",))
    c("import-fps-nan", num, [*imp[:-3], "--fps", "nan", "--out", str(out / "d2")],
      expect="--fps", absent=(out / "d2",))
    c("import-max-dt-1e300", num, [*imp, "--max-dt", "1e300", "--out", str(out / "d3")],
      expect="--max-dt", absent=(out / "d3",))
    c("import-depth-scale-inf", num, [*imp, "--depth-scale", "inf", "--out", str(out / "d4")],
      expect="--depth-scale", absent=(out / "d4",))
    c("build-tolerance-inf", num, ["dataset", "build", str(ws), "--out", str(out / "b1"),
                                   "--tolerance", "inf"], expect="--tolerance")
    c("build-seed-negative", num, ["dataset", "build", str(ws), "--out", str(out / "b2"),
                                   "--seed", "-1"], expect="--seed")
    c("build-keep-nan", num, ["dataset", "build", str(ws / "sess"), "--out",
                              str(out / "b3"), "--keep", "nan:5"], expect="finite",
      absent=(out / "b3",))
    c("train-lr-nan", num, ["train", str(ws), "--out", str(out / "m.pt"), "--lr", "nan"],
      expect="--lr")
    c("train-seed-negative", num, ["train", str(ws), "--out", str(out / "m.pt"), "--seed",
                                   "-1"], expect="--seed")
    c("train-threads-negative", num, ["train", str(ws), "--out", str(out / "m.pt"),
                                      "--threads", "-2"], expect="--threads")
    c("export-opset-huge", num, ["export", "m.pt", "--onnx", "--opset", "99999"],
      expect="--opset")
    int8 = ["export", "m.pt", "--int8", "--calibrate", str(ws)]
    c("export-int8-rows-zero", num, [*int8, "--calibration-rows", "0"],
      expect="--calibration-rows")
    c("export-int8-yaw-bound-nan", num, [*int8, "--max-yaw-loss-deg", "nan"],
      expect="--max-yaw-loss-deg")
    c("sim-rate-zero", num, ["sim", "--rate", "0"], expect="--rate")
    c("timesync-count-zero", num, ["timesync", "check", "sim", "--count", "0"],
      expect="--count")
    c("timesync-port-huge", num, ["timesync", "serve", "--port", "70000"], expect="--port")
    c("shim-port-huge", num, ["shim", "--port", "70000"], expect="--port")
    c("arm-speed-nan", num, ["arm-pose", "go", "viewing", "--speed", "nan"], expect="--speed")
    c("demo-seed-negative", num, ["demo", "--seed", "-5"], expect="--seed")

    # dataset build: a frame that does not decode completely is rejected and counted
    _session_with_truncated_jpeg(ws)
    c("build-truncated-jpeg", "truncated frames",
      ["dataset", "build", str(ws / "sess"), "--out", str(out / "b4"), "--no-plot"], rc=0,
      expect="truncated_image")

    # output paths checked before the work starts
    afile = ws / "a-file"
    afile.write_text("not a folder\n")
    c("run-summary-under-a-file", "output paths",
      ["run", "--seconds", "1", "--summary", str(afile / "s.json")], expect="cannot write")
    c("import-out-under-a-file", "output paths", [*imp, "--out", str(afile / "d")],
      expect="cannot write")
    c("export-int8-under-a-file", "output paths",
      [*int8, "--onnx", str(afile / "m.int8.onnx")], expect="cannot write")
    if ro_dir is not None:
        c("run-summary-read-only", "output paths",
          ["run", "--seconds", "1", "--summary", str(ro_dir / "s.json")],
          expect="cannot write", absent=(ro_dir / "s.json",))
        c("import-out-read-only", "output paths", [*imp, "--out", str(ro_dir / "d")],
          expect="cannot write", absent=(ro_dir / "d",))
        c("export-int8-read-only", "output paths",
          [*int8, "--onnx", str(ro_dir / "m.int8.onnx")], expect="cannot write",
          absent=(ro_dir / "m.int8.onnx",))
        c("sim-snapshot-read-only", "output paths",
          ["sim", "--seconds", "1", "--snapshot", str(ro_dir / "x.png")],
          expect="cannot write", absent=(ro_dir / "x.png",))

    # symbolic links among the frames are stored as their targets
    linked = ws / "linked"
    linked.mkdir()
    for p in sorted(frames.iterdir()):
        (linked / p.name).symlink_to(os.path.relpath(p, linked))
    c("import-symlinked-frames", "symbolic links",
      ["dataset", "import", str(linked), "--poses", str(poses), "--fps", "5", "--no-plot",
       "--out", str(out / "d5")], rc=0, expect="40 of 40 frames imported",
      check=_no_links(out / "d5"))

    # map files: the header hashed and checked, sizes bounded before anything is inflated
    cases += _forged_maps(ws, model, bomb_bytes)

    # images: the size from the header, bounded, before any decode
    bombs = ws / "bomb-frames"
    write_frames(bombs, 20)
    (bombs / "000005.png").write_bytes(png_bomb())
    c("import-png-bomb-among-frames", "memory bombs",
      ["dataset", "import", str(bombs), "--poses", str(poses), "--fps", "5", "--no-plot",
       "--out", str(out / "d6")], rc=0, expect="image_too_large")
    alone = ws / "bomb-alone"
    alone.mkdir()
    (alone / "000000.png").write_bytes(png_bomb())
    c("import-png-bomb-alone", "memory bombs",
      ["dataset", "import", str(alone), "--poses", str(poses), "--fps", "5", "--no-plot",
       "--out", str(out / "d7")], expect="image_too_large", absent=(out / "d7",))
    bomb_ds = _dataset_with_frame(ws, "bomb-ds", png_bomb())
    c("train-png-bomb", "memory bombs",
      ["train", str(bomb_ds), "--out", str(out / "t.pt"), "--epochs", "1", "--arch",
       "cnn_bn", "--input-size", "48x36"], expect="60000x60000", absent=(out / "t.pt",))
    c("map-build-png-bomb", "memory bombs",
      ["map", "build", str(bomb_ds), "--out", str(out / "bomb-map.npz")],
      expect="60000x60000", absent=(out / "bomb-map.npz",), owner="lead")
    if big:
        huge = ws / "huge-frames"
        huge.mkdir()
        big_grey_png(huge / "000000.png", 16000)
        for i in range(1, 4):
            shutil.copyfile(huge / "000000.png", huge / f"{i:06d}.png")
        c("import-four-16000px-pngs", "memory bombs",
          ["dataset", "import", str(huge), "--poses", str(poses), "--fps", "5", "--no-plot",
           "--out", str(out / "d8")], expect="image_too_large 4", absent=(out / "d8",))

    # special files as inputs: refused at once, never read
    fifo_csv = ws / "poses-fifo.csv"
    os.mkfifo(fifo_csv)
    c("import-poses-fifo", "special files",
      [*imp, "--poses", str(fifo_csv), "--out", str(out / "d9")], expect="FIFO",
      absent=(out / "d9",))
    c("import-poses-dev-zero", "special files",
      [*imp, "--poses", "/dev/zero", "--out", str(out / "d10")], expect="device",
      absent=(out / "d10",))
    fifo_cfg = ws / "robot-fifo.yaml"
    os.mkfifo(fifo_cfg)
    c("config-fifo", "special files", ["-c", str(fifo_cfg), "doctor"], expect="FIFO")

    # times past int64 nanoseconds
    ts = "timestamps"
    c("tum-groundtruth-1e20", ts, ["dataset", "import", "--tum-rgbd",
                                   str(_tum_with(ws, "tum-gt", gt_time="1e20")), "--no-plot",
                                   "--out", str(out / "d11")], expect="int64",
      absent=(out / "d11",))
    c("tum-rgb-99999999999", ts, ["dataset", "import", "--tum-rgbd",
                                  str(_tum_with(ws, "tum-rgb", rgb_time="99999999999")),
                                  "--no-plot", "--out", str(out / "d12")], expect="int64",
      absent=(out / "d12",))
    named = ws / "named"
    write_frames(named, 1, start=0)
    (named / "000000.png").rename(named / ("9" * 20 + ".png"))
    c("frame-name-past-int64", ts, ["dataset", "import", str(named), "--poses", str(poses),
                                    "--no-plot", "--out", str(out / "d13")], expect="int64",
      absent=(out / "d13",))
    csv_big = write_poses_csv(ws / "poses-big-t.csv", 40, t_ns=[10**20] * 40)
    c("csv-t-ns-past-int64", ts, [*imp, "--poses", str(csv_big), "--out", str(out / "d14")],
      expect="int64", absent=(out / "d14",))

    # near-empty imports
    odd = ws / "odd-first"
    write_frames(odd, 40, first_size=(66, 48))
    c("import-odd-first-frame", "near-empty imports",
      ["dataset", "import", str(odd), "--poses", str(poses), "--fps", "5", "--no-plot",
       "--out", str(out / "d15")], rc=0, expect="39 of 40 frames imported")
    mixed = ws / "mixed"
    write_frames(mixed, 20)
    write_frames(mixed, 20, size=(80, 60), start=20)
    c("import-two-sizes-half-each", "near-empty imports",
      ["dataset", "import", str(mixed), "--poses", str(poses), "--fps", "5", "--no-plot",
       "--out", str(out / "d16")], expect="sizes", absent=(out / "d16",))
    bom = write_poses_csv(ws / "poses-bom.csv", 40, bom=True)
    c("import-csv-with-bom", "near-empty imports",
      [*imp[:4], str(bom), *imp[5:], "--out", str(out / "d17")], rc=0,
      expect="40 of 40 frames imported")
    return cases


def verdict(case: Case, rc: int | None, out: str, err: str) -> str | None:
    """``None`` when the command did what ``case`` asks, else what went wrong (one line)."""
    if rc is None:
        return "hung (killed after the time limit)"
    if "Traceback" in err or "Traceback" in out:
        return f"traceback: {err.strip().splitlines()[-1][:120] if err.strip() else ''}"
    if rc != case.rc:
        last = (err.strip().splitlines() or [""])[-1][:120]
        return f"exit {rc}, not {case.rc}: {last}"
    if rc == 2:
        errors = [ln for ln in err.splitlines() if ": error: " in ln]
        if len(errors) != 1:
            return f"{len(errors)} error lines"
        if case.expect and case.expect not in errors[0]:
            return f"the error does not say {case.expect!r}: {errors[0][:120]}"
    elif case.expect and case.expect not in out + err:
        return f"the output does not say {case.expect!r}"
    left = [str(p) for p in case.absent if p.exists() or p.is_symlink()]
    if left:
        return f"left behind: {', '.join(left)}"
    if case.check is not None:
        return case.check()
    return None


def error_line(err: str) -> str:
    """The ``youbotloc CMD: error: ...`` line of a run (or its last line)."""
    lines = [ln for ln in err.splitlines() if ": error: " in ln] or err.strip().splitlines()
    return lines[-1] if lines else ""
