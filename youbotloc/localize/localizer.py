"""Single-frame localization against a map: retrieval, several geometric verifications, PnP,
strict acceptance. See docs/localize.md for the method and the calibrated thresholds."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from youbotloc.geometry import camera_planar, wrap_angle
from youbotloc.localize.api import GeometricFix, MapGeometry, PlaceCheck
from youbotloc.localize.config import (
    Gates,
    LocalizerConfig,
    gates_from_header,
    map_config_from_header,
)
from youbotloc.localize.errors import MapError
from youbotloc.localize.features import (
    Extractor,
    Retrieval,
    global_descriptor,
    ratio_matches,
    to_gray,
)
from youbotloc.localize.mapfile import load_map
from youbotloc.localize.pnp import PnPResult, planar_cov, pose_distance, solve
from youbotloc.localize.points3d import undistort
from youbotloc.types import Pose2D
from youbotloc.youbot.kinematics import camera_to_base_2d


@dataclass
class _Candidate:
    keyframe: int
    matches: int
    res: PnPResult
    pose: Pose2D | None = None
    pairs: np.ndarray | None = None  # (M, 2): query feature, map point (global index)


class MapLocalizer:
    """Localizes rectified frames of the map's eye and size against a map file.

    Use :meth:`open`. ``label_frame`` says what the poses locate (``camera`` or ``base``),
    ``sha256`` is the map file's hash (pin it in the runtime config), ``image_size`` the
    (width, height) it expects, ``rows`` the dataset rows it was built from.
    """

    def __init__(self, arrays: dict[str, np.ndarray], meta: dict[str, Any], sha256: str,
                 config: LocalizerConfig, path: Path | None = None,
                 gates: Gates | None = None) -> None:
        self.path = path
        self.meta = meta
        self.sha256 = sha256
        self.config = config
        self.label_frame = str(meta.get("label_frame", "camera"))
        if self.label_frame not in ("camera", "base"):
            raise MapError(f"{path}: map label_frame {self.label_frame!r} unknown")
        size = meta.get("image_size") or [0, 0]
        self.image_size = (int(size[0]), int(size[1]))
        kin = meta.get("intrinsics") or {}
        try:
            fx, fy, cx, cy = (float(kin[n]) for n in ("fx", "fy", "cx", "cy"))
        except (KeyError, TypeError, ValueError) as err:
            raise MapError(f"{path}: map intrinsics unreadable") from err
        self.K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        dist = kin.get("distortion")
        try:
            self.distortion = None if not dist else np.asarray([float(v) for v in dist])
        except (TypeError, ValueError) as err:
            raise MapError(f"{path}: map distortion coefficients unreadable") from err
        if self.distortion is not None and (self.distortion.size not in (4, 5, 8, 12, 14)
                                            or not np.all(np.isfinite(self.distortion))):
            raise MapError(f"{path}: map distortion: 4, 5, 8, 12 or 14 finite coefficients")
        self.rows = np.asarray(meta.get("rows", []), np.int64)
        fh = meta.get("frame_sha256")
        #: the content hashes of the frames the map was built from (None: not recorded)
        self.frame_hashes: np.ndarray | None = None if fh is None else np.asarray(fh, str)
        self.keyframe_rows = arrays["kf_rows"]
        self.dataset_sha256 = str((meta.get("dataset") or {}).get("manifest_sha256", ""))
        self.split_kind = meta.get("split_kind")
        self.map_config = map_config_from_header(meta.get("config") or {}, f"{path}: map header")
        cal = meta.get("calibration") or {}
        self.calibration: dict[str, Any] = cal if isinstance(cal, dict) else {}
        calibrated = self.calibration.get("gates")
        #: the gates in force: the config's overrides on the map's calibrated gates (``gates``
        #: forces a set: the calibration's probe)
        self.gates = gates or config.gates(
            gates_from_header(calibrated, f"{path}: map calibration")
            if calibrated is not None else None)
        self._fallback_cov = _fallback_cov(self.calibration, "retrieval")
        self._kf_label = arrays["kf_label"]
        self._kf_t_map_cam = arrays["kf_t_map_cam"]
        self._retrieval = Retrieval(arrays["kf_global"])
        self._start = arrays["kf_start"]
        self._kp = arrays["kp"]
        self._desc = arrays["desc"]
        self._xyz = arrays["xyz"].astype(np.float64)
        t_bc = meta.get("t_base_cam")
        self._offset: Pose2D | None = None
        if self.label_frame == "base":
            if t_bc is None:
                raise MapError(f"{path}: base-frame map without the camera mount (t_base_cam)")
            self._offset = camera_planar(np.asarray(t_bc, np.float64))
        mc = self.map_config
        self._ext = Extractor(mc.features, config.n_features,
                              tuple(mc.grid),  # type: ignore[arg-type]
                              (mc.fast_threshold, mc.min_fast_threshold), mc.normalize)
        self._matcher = cv2.BFMatcher(self._ext.norm)
        if config.threads is not None:
            cv2.setNumThreads(int(config.threads))

    @classmethod
    def open(cls, path: str | Path, *, expect_sha256: str | None = None,
             config: LocalizerConfig | None = None) -> MapLocalizer:
        """Load and check a map file (:class:`MapError` with one line when it is refused)."""
        arrays, meta, sha = load_map(path, expect_sha256)
        return cls(arrays, meta, sha, config or LocalizerConfig(), Path(path))

    @property
    def calibrated(self) -> bool:
        """The map's gates were learnt from its select rows (else: the conservative set)."""
        return self.calibration.get("gates") is not None

    def undistort(self, xy: np.ndarray) -> np.ndarray:
        """Pixel coordinates of the map's pinhole camera for raw image pixels ``xy``."""
        return undistort(xy, self.K, self.distortion)

    @property
    def keyframes(self) -> int:
        return len(self._kf_label)

    @property
    def points(self) -> int:
        return len(self._kp)

    def geometry(self) -> MapGeometry:
        """The keyframes' camera poses and the map points, for views."""
        return MapGeometry(self._kf_t_map_cam, self._xyz)

    def close(self) -> None:
        """Release the map's arrays."""
        self._kp = self._desc = self._xyz = np.zeros((0, 2))

    def __enter__(self) -> MapLocalizer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- conversions --------------------------------------------------------------------
    def to_label(self, t_map_cam: np.ndarray) -> Pose2D:
        """The planar pose in the map's label frame of a camera pose."""
        cam = camera_planar(t_map_cam)
        if self._offset is None:
            return cam
        return camera_to_base_2d(cam, self._offset)

    # -- localization -------------------------------------------------------------------
    def localize(self, image_bgr: np.ndarray, *, prior: Pose2D | None = None,
                 prior_cov: np.ndarray | None = None) -> GeometricFix:
        """Localize one rectified frame; a rejected frame has no pose (see REJECT_REASONS)."""
        t0 = time.perf_counter()
        fix = self._localize(image_bgr, prior, prior_cov)
        ms = (time.perf_counter() - t0) * 1e3
        return replace(fix, compute_ms=ms)

    def _localize(self, image: np.ndarray, prior: Pose2D | None,
                  prior_cov: np.ndarray | None) -> GeometricFix:
        img = np.asarray(image)
        if img.ndim not in (2, 3) or img.dtype != np.uint8:
            raise MapError(f"localize: expected a uint8 image, got {img.dtype} {img.shape}")
        w, h = self.image_size
        if (w, h) != (0, 0) and img.shape[:2] != (h, w):
            raise MapError(f"localize: image is {img.shape[1]}x{img.shape[0]}, the map was "
                           f"built at {w}x{h}")
        if prior is not None and not all(math.isfinite(v) for v in (prior.x, prior.y,
                                                                     prior.yaw)):
            prior, prior_cov = None, None
        gray = to_gray(img)
        xy, desc = self._ext(gray)
        return self._localize_features(xy, desc, global_descriptor(gray), prior, prior_cov)

    def localize_features(self, xy: np.ndarray, desc: np.ndarray, global_map: np.ndarray, *,
                          prior: Pose2D | None = None,
                          prior_cov: np.ndarray | None = None) -> GeometricFix:
        """Localize from features already extracted (pixels ``xy`` (N, 2), descriptors of
        the map's kind, and :func:`~youbotloc.localize.features.global_descriptor` of the
        grey image): what :meth:`localize` does after extraction."""
        t0 = time.perf_counter()
        xy = np.asarray(xy, np.float32).reshape(-1, 2)
        desc = np.ascontiguousarray(desc)
        if len(desc) != len(xy) or desc.dtype != self._desc.dtype or (
                len(desc) and desc.shape[1:] != self._desc.shape[1:]):
            raise MapError(f"localize: {len(xy)} keypoints with descriptors {desc.dtype} "
                           f"{desc.shape} do not fit the map's {self._desc.dtype} "
                           f"{self._desc.shape[1:]}")
        if prior is not None and not all(math.isfinite(v) for v in (prior.x, prior.y,
                                                                     prior.yaw)):
            prior, prior_cov = None, None
        fix = self._localize_features(xy, desc, global_map, prior, prior_cov)
        return replace(fix, compute_ms=(time.perf_counter() - t0) * 1e3)

    def _localize_features(self, xy: np.ndarray, desc: np.ndarray, global_map: np.ndarray,
                           prior: Pose2D | None, prior_cov: np.ndarray | None) -> GeometricFix:
        cfg = self.config
        raw_xy, xy = xy, self.undistort(xy)
        gate = self._gate(prior_cov)
        order = self._retrieve(global_map, prior, gate)
        if len(xy) < self.gates.min_matches:
            return self._fallback(GeometricFix(False, "too_few_matches", matches=0), order,
                                  [], prior, prior_cov)
        if order.size == 0:
            return self._fallback(GeometricFix(False, "no_candidates"), order, [], prior,
                                  prior_cov)
        places = self._places(order)
        cands: list[_Candidate] = []
        best: _Candidate | None = None  # of the places verified so far
        g = self.gates
        for n, kf in enumerate(places):
            # past min_places (look-alike places among them are caught): stop once the best
            # is decisive
            if best is not None and n >= cfg.min_places and \
                    best.res.inliers >= g.early_exit_inliers:
                break
            c = self._verify(kf, xy, desc,
                             0 if best is None else cfg.ambiguity_ratio * best.res.inliers)
            cands.append(c)
            if c.res.ok and (best is None or c.res.inliers > best.res.inliers):
                best = c
        local = None
        if best is not None and best.res.inliers < self.gates.local_map_below:
            local = self._local_map(best, xy, desc)
        fix = self._decide(cands, prior, prior_cov, gate, len(cands), local, raw_xy)
        return self._fallback(fix, order, cands, prior, prior_cov)

    def _fallback(self, fix: GeometricFix, order: np.ndarray, cands: list[_Candidate],
                  prior: Pose2D | None, prior_cov: np.ndarray | None) -> GeometricFix:
        """A rejected ``fix`` with its fallback pose (``localizer.fallback``): the pose of
        the best-verified keyframe (most inliers, else most matches, else the best
        retrieved) for ``auto`` and ``retrieval`` (the CNN, the other ``auto`` choice, is the
        caller's), or the prior."""
        if fix.accepted:
            return fix
        want = self.config.fallback
        if want == "prior":
            if prior is None:
                return fix
            return replace(fix, fallback=prior, fallback_source="prior",
                           fallback_cov=None if prior_cov is None else np.asarray(prior_cov))
        if want not in ("auto", "retrieval"):
            return fix
        kf = -1
        if cands:
            best = max(cands, key=lambda c: (c.res.inliers, c.matches))
            kf = best.keyframe
        elif order.size:
            kf = int(order[0])
        if kf < 0:
            return fix
        lab = self._kf_label[kf]
        return replace(fix, fallback=Pose2D(float(lab[0]), float(lab[1]), float(lab[2])),
                       fallback_source="retrieval", fallback_cov=self._fallback_cov)

    def _gate(self, prior_cov: np.ndarray | None) -> tuple[float, float]:
        """(metres, radians) around the prior that retrieval keeps."""
        cfg = self.config
        if prior_cov is not None:
            c = np.asarray(prior_cov, np.float64)
            if c.shape == (3, 3) and np.all(np.isfinite(c)):
                sxy = math.sqrt(max(float(np.max(np.linalg.eigvalsh(c[:2, :2]))), 0.0))
                syaw = math.sqrt(max(float(c[2, 2]), 0.0))
                return (max(cfg.prior_min_m, cfg.prior_sigmas * sxy),
                        max(math.radians(cfg.prior_min_deg), cfg.prior_sigmas * syaw))
        return cfg.prior_gate_m, math.radians(cfg.prior_gate_deg)

    def _retrieve(self, global_map: np.ndarray, prior: Pose2D | None,
                  gate: tuple[float, float]) -> np.ndarray:
        score = self._retrieval.scores(global_map)
        keep = np.ones(len(score), bool)
        if prior is not None:
            lab = self._kf_label
            d = np.hypot(lab[:, 0] - prior.x, lab[:, 1] - prior.y)
            a = np.abs(np.angle(np.exp(1j * (lab[:, 2] - prior.yaw))))
            keep = (d <= gate[0]) & (a <= gate[1])
        idx = np.flatnonzero(keep)
        order = idx[np.argsort(-score[idx], kind="stable")]
        return order[: self.config.top_k]

    def _places(self, order: np.ndarray) -> list[int]:
        """The best-ranked keyframe of each distinct place, in rank order."""
        cfg = self.config
        lab = self._kf_label
        chosen: list[int] = []
        for kf in order:
            p = lab[kf]
            far = True
            for c in chosen:
                q = lab[c]
                if (math.hypot(p[0] - q[0], p[1] - q[1]) < cfg.place_sep_m
                        and abs(wrap_angle(p[2] - q[2])) < math.radians(cfg.place_sep_deg)):
                    far = False
                    break
            if far:
                chosen.append(int(kf))
                if len(chosen) >= cfg.places:
                    break
        return chosen

    def _verify(self, kf: int, xy: np.ndarray, desc: np.ndarray, bound: float) -> _Candidate:
        """Match to keyframe ``kf`` and solve; a keyframe with fewer matches than ``bound``
        cannot have enough inliers to matter and is not solved."""
        cfg = self.config
        s, e = int(self._start[kf]), int(self._start[kf + 1])
        k = cfg.precheck_stride
        if bound > 0 and k > 0 and len(desc) >= 4 * k:
            # a cheap look first: every k-th query feature. A place whose share of matches
            # there, doubled, cannot reach the bound is not matched in full
            sub = ratio_matches(self._matcher, desc[::k], self._desc[s:e], cfg.ratio,
                                cfg.mutual)
            if 2 * len(sub) * k < bound:
                return _Candidate(kf, len(sub) * k, PnPResult(False, "too_few_matches"))
        m = ratio_matches(self._matcher, desc, self._desc[s:e], cfg.ratio, cfg.mutual)
        m[:, 1] += s
        if len(m) < max(self.gates.min_matches, bound):
            return _Candidate(kf, len(m), PnPResult(False, "too_few_matches"), pairs=m)
        return self._solve(kf, xy, m)

    def _solve(self, kf: int, xy: np.ndarray, m: np.ndarray) -> _Candidate:
        cfg = self.config
        g = self.gates
        res = solve(self._xyz[m[:, 1]], xy[m[:, 0]], self.K, ransac_px=g.ransac_px,
                    iters=cfg.ransac_iters, method=cfg.ransac_method,
                    min_inliers=g.min_inliers)
        pose = self.to_label(res.t_map_cam) if res.ok else None
        return _Candidate(kf, len(m), res, pose, m)

    def _local_map(self, seed: _Candidate, xy: np.ndarray, desc: np.ndarray
                   ) -> _Candidate | None:
        """The query matched against the local map around ``seed``'s solved pose: its
        keyframe's matches, then those of up to ``local_map_keyframes`` keyframes within
        ``local_map_m`` / ``local_map_deg`` of that pose (nearest first; each query feature
        keeps its first map point), solved together. None when no neighbour adds a match."""
        cfg = self.config
        assert seed.pose is not None and seed.pairs is not None
        lab = self._kf_label
        d = np.hypot(lab[:, 0] - seed.pose.x, lab[:, 1] - seed.pose.y)
        a = np.abs(np.angle(np.exp(1j * (lab[:, 2] - seed.pose.yaw))))
        near = np.flatnonzero((d <= cfg.local_map_m) & (a <= math.radians(cfg.local_map_deg)))
        near = near[near != seed.keyframe]
        # nearest first, a radian of heading weighing like a metre
        near = near[np.argsort(d[near] + a[near], kind="stable")][: cfg.local_map_keyframes]
        if near.size == 0:
            return None
        taken = np.zeros(len(xy), bool)
        taken[seed.pairs[:, 0]] = True
        parts = [seed.pairs]
        for kf in near:
            free = np.flatnonzero(~taken)  # only query features without a map point yet
            s, e = int(self._start[kf]), int(self._start[kf + 1])
            m = ratio_matches(self._matcher, desc[free], self._desc[s:e], cfg.ratio,
                              cfg.mutual)
            if len(m):
                m[:, 0] = free[m[:, 0]]
                m[:, 1] += s
                taken[m[:, 0]] = True
                parts.append(m)
        if len(parts) == 1:
            return None
        return self._solve(seed.keyframe, xy, np.concatenate(parts))

    def _rival(self, best: _Candidate, cands: list[_Candidate]) -> _Candidate | None:
        cfg = self.config
        assert best.pose is not None
        for c in cands:
            if c is best or not c.res.ok or c.pose is None:
                continue
            d, a = pose_distance(c.pose, best.pose)
            if ((d > cfg.ambiguity_m or a > math.radians(cfg.ambiguity_deg))
                    and c.res.inliers >= cfg.ambiguity_ratio * best.res.inliers):
                return c
        return None

    def _decide(self, cands: list[_Candidate], prior: Pose2D | None,
                prior_cov: np.ndarray | None, gate: tuple[float, float],
                n_verified: int, local: _Candidate | None = None,
                raw_xy: np.ndarray | None = None) -> GeometricFix:
        """Choose by inliers, then apply every gate. ``local``, the local-map solution around
        the best place, replaces that place's own when it has more inliers and agrees with
        it; rivals are still weighed against the place's single-keyframe inliers (the same
        measure as theirs)."""
        cfg = self.config
        places = [_check(c) for c in cands]
        if local is not None:
            places.append(_check(local, local=True))
        good = [c for c in cands if c.res.ok]
        if not good:
            best_m = max(cands, key=lambda c: c.matches)
            reasons = [c.res.reason for c in cands]
            reason = ("too_few_matches" if all(r == "too_few_matches" for r in reasons)
                      else next(r for r in ("degenerate", "non_finite", "too_few_inliers")
                                if r in reasons))
            return GeometricFix(False, reason, matches=best_m.matches, keyframe=best_m.keyframe,
                                candidates=n_verified, places=tuple(places),
                                chosen=cands.index(best_m))
        place = max(good, key=lambda c: c.res.inliers)
        best = place
        if local is not None and local.res.ok and local.res.inliers > place.res.inliers:
            assert local.pose is not None and place.pose is not None
            d, a = pose_distance(local.pose, place.pose)
            if d <= cfg.ambiguity_m and a <= math.radians(cfg.ambiguity_deg):
                best = local
        res = best.res
        assert res.rvec is not None and res.tvec is not None and res.cov6 is not None
        raw_cov = planar_cov(res.rvec, res.tvec, res.cov6, self.to_label)
        common: dict[str, Any] = {
            "inliers": res.inliers, "matches": best.matches, "reproj_px": res.reproj_px,
            "keyframe": best.keyframe, "candidates": n_verified, "places": tuple(places),
            "chosen": len(places) - 1 if best is local else cands.index(best),
            "raw_cov": raw_cov, "inlier_uv": _inlier_uv(best, raw_xy)}
        g = self.gates
        if res.inliers < g.min_inliers:
            return GeometricFix(False, "too_few_inliers", **common)
        if res.inliers < g.min_inlier_share * best.matches:
            return GeometricFix(False, "low_inlier_share", **common)
        if not res.reproj_px <= g.max_reproj_px:
            return GeometricFix(False, "reprojection", **common)
        if res.cells < g.min_inlier_cells:
            return GeometricFix(False, "degenerate", **common)
        if self._rival(place, good) is not None:
            return GeometricFix(False, "ambiguous", **common)
        assert best.pose is not None
        t = res.t_map_cam
        cov = g.cov_scale * raw_cov
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(cov))):
            return GeometricFix(False, "non_finite", **common)
        if prior is not None and not self._agrees(best.pose, cov, prior, prior_cov, gate):
            return GeometricFix(False, "far_from_prior", **common)
        return GeometricFix(True, None, best.pose, cov, t, **common)

    def _agrees(self, pose: Pose2D, cov: np.ndarray, prior: Pose2D,
                prior_cov: np.ndarray | None, gate: tuple[float, float]) -> bool:
        d, a = pose_distance(pose, prior)
        if prior_cov is not None:
            c = np.asarray(prior_cov, np.float64)
            if c.shape == (3, 3) and np.all(np.isfinite(c)):
                r = np.array([pose.x - prior.x, pose.y - prior.y, wrap_angle(pose.yaw - prior.yaw)])
                s = c + cov
                try:
                    chi2 = float(r @ np.linalg.solve(s, r))
                except np.linalg.LinAlgError:
                    return False
                # a floor of a third of the retrieval gate's minimum, so an over-confident
                # prior does not reject a fix a few centimetres away
                floor_m = self.config.prior_min_m / 3
                floor_rad = math.radians(self.config.prior_min_deg) / 3
                return chi2 <= self.config.prior_chi2 or (d <= floor_m and a <= floor_rad)
        return d <= gate[0] and a <= gate[1]


def _inlier_uv(c: _Candidate, raw_xy: np.ndarray | None) -> np.ndarray | None:
    """The pixels (as given) of ``c``'s PnP inliers: a few hundred points, for views."""
    idx = c.res.inlier_idx
    if raw_xy is None or c.pairs is None or idx is None:
        return None
    return np.asarray(raw_xy, np.float32)[c.pairs[idx.reshape(-1), 0]]


def _check(c: _Candidate, local: bool = False) -> PlaceCheck:
    """What the gates see of a verified candidate."""
    r = c.res
    return PlaceCheck(c.keyframe, c.matches, r.inliers if r.ok else 0,
                      r.reproj_px if r.ok else float("nan"), r.cells if r.ok else 0.0,
                      c.pose, r.t_map_cam if r.ok else None, local)


def _fallback_cov(calibration: dict[str, Any], source: str) -> np.ndarray | None:
    """The covariance of a fallback source as the map's select rows measured it."""
    fb = (calibration.get("fallback") or {}).get(source) or {}
    c = fb.get("cov")
    if c is None:
        return None
    try:
        m = np.asarray(c, np.float64)
    except (TypeError, ValueError) as err:
        raise MapError(f"map calibration: fallback {source} covariance unreadable") from err
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise MapError(f"map calibration: fallback {source} covariance is not a finite 3x3")
    return m
