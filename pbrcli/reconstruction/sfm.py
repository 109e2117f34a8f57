"""Structure from motion with pycolmap (CPU): a sparse cloud from colour frames and the logged poses.

For logs with colour but no depth. Steps:

1. SIFT features on every frame (pinhole intrinsics from the log, shared by
   all frames) and sequential matching (each frame with its ``overlap`` next
   frames, as they come in a mapping pass), with two-view geometric
   verification;
2. triangulation with the logged poses held as known (``cam_from_world =
   (T_w_c)^-1``), then bundle adjustment of the points with the poses and
   intrinsics held (refining the poses too was measured to bend the model,
   see :func:`reconstruct_sfm`), and a similarity transform (Sim3, Umeyama)
   of the camera centres onto the logged ones (the identity here; it
   matters for step 3);
3. when triangulation with the known poses yields too few points, or a mean
   reprojection error above :data:`MAX_REPROJECTION_PX` (the logged poses
   disagree with the images: drift), incremental mapping from scratch, its
   largest model aligned to the logged camera centres by a Sim3 refitted on
   the inliers.

COLMAP puts pixel centres at +0.5 (the image's corner at 0), ROS at 0, so
the principal point is shifted by half a pixel on the way in. Dense
multi-view stereo needs CUDA in COLMAP and is out of scope: the result is
the sparse cloud of triangulated features, coloured.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.config import Config
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import invert
from pbrcli.io.clouds import Cloud
from pbrcli.reconstruction import NotReconstructed

FloatArray = NDArray[np.float64]

#: Triangulation with the logged poses is trusted when it gives at least this many points ...
MIN_POINTS = 100
#: ... with a mean reprojection error below this (px): above it the logged poses disagree with
#: the images (drift), and a model built from the images alone, then placed by Sim3, is better
#: (measured on the simulated granite_dells pass: 1.76 px, shape error 100 mm held at the log;
#: 0.29 px, 8.4 mm from incremental mapping).
MAX_REPROJECTION_PX = 1.0


class SfmFailed(NotReconstructed):
    """pycolmap could not reconstruct the frames (no features, no matches, no model)."""


def _write_images(folder: Path, colors: list[NDArray[np.uint8]]) -> list[str]:
    import cv2

    names = []
    for i, c in enumerate(colors):
        name = f"{i:05d}.png"
        cv2.imwrite(str(folder / name), np.ascontiguousarray(c[:, :, ::-1]))  # OpenCV writes BGR
        names.append(name)
    return names


def _known_pose_model(db: Any, names: list[str], T_w_c: FloatArray) -> Any:
    """A pycolmap Reconstruction holding the database's cameras and frames at the given poses."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    for c in db.read_all_cameras():
        rec.add_camera(c)
    for r in db.read_all_rigs():
        rec.add_rig(r)
    images = {im.name: im for im in db.read_all_images()}
    frames = {f.frame_id: f for f in db.read_all_frames()}
    for i, name in enumerate(names):
        im = images[name]
        f = frames[im.frame_id]
        T_c_w = invert(T_w_c[i])
        f.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(T_c_w[:3, :3]), T_c_w[:3, 3])
        rec.add_frame(f)
        rec.add_image(im)
        rec.register_frame(f.frame_id)
    return rec


def _centres(rec: Any) -> dict[str, FloatArray]:
    out = {}
    for im in rec.images.values():
        if im.has_pose:
            out[im.name] = np.asarray(im.projection_center(), dtype=float)
    return out


def umeyama(src: FloatArray, dst: FloatArray) -> tuple[float, FloatArray, FloatArray]:
    """Similarity ``dst ~ s R src + t`` minimising the squared residuals (Umeyama 1991); (s, R, t).

    ``src`` and ``dst`` are (N, 3), N >= 3 and not collinear.
    """
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1.0  # a reflection is not a rotation
    R = U @ D @ Vt
    var = float((a ** 2).sum() / len(src))
    scale = float(np.trace(np.diag(S) @ D) / var) if var > 0 else 1.0
    return scale, R, mu_d - scale * R @ mu_s


def _align(rec: Any, names: list[str], T_w_c: FloatArray, ransac: bool) -> float:
    """Move ``rec`` by the Sim3 that maps its camera centres onto the logged ones; RMS residual (m).

    With ``ransac`` (a model built from scratch, possibly with wrong
    registrations) the fit is repeated on the centres within 3x the median
    residual of the first fit.
    """
    import pycolmap

    logged = {n: T_w_c[i, :3, 3] for i, n in enumerate(names)}
    centres = _centres(rec)
    common = [n for n in centres if n in logged]
    if len(common) < 3:
        raise SfmFailed(f"only {len(common)} frames registered: too few to georeference the model")
    src = np.array([centres[n] for n in common])
    dst = np.array([logged[n] for n in common])
    s, R, t = umeyama(src, dst)
    if ransac:
        res = np.linalg.norm(s * src @ R.T + t - dst, axis=1)
        keep = res <= 3 * max(float(np.median(res)), 1e-3)
        if keep.sum() >= 3:
            s, R, t = umeyama(src[keep], dst[keep])
    rec.transform(pycolmap.Sim3d(s, pycolmap.Rotation3d(R), t))
    moved = _centres(rec)
    return float(np.sqrt(np.mean([np.sum((moved[n] - logged[n]) ** 2) for n in common])))


def reconstruct_sfm(colors: list[NDArray[np.uint8]], T_w_c: FloatArray, camera: CameraModel, cfg: Config,
                    progress: Callable[[str, int, int], None], report: dict[str, Any],
                    overlap: int = 8) -> Cloud:
    """Sparse coloured cloud (world frame) of the frames ``colors`` at logged poses ``T_w_c`` (N, 4, 4)."""
    import pycolmap

    pycolmap.logging.minloglevel = 2  # COLMAP's INFO lines would drown the command's summary
    # reconstruction.reproducible: COLMAP's RANSAC draws from its own generator and its
    # threads race, so one seed and one thread each (two runs on the sample differed, 2883 vs 2686 points).
    threads = 1 if cfg.reconstruction.reproducible else -1
    if cfg.reconstruction.reproducible:
        pycolmap.set_random_seed(int(cfg.seed))
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = threads
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = threads
    pipeline = pycolmap.IncrementalPipelineOptions()
    pipeline.num_threads = threads
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="pbrmap-sfm-") as tmp:
        work = Path(tmp)
        (work / "images").mkdir()
        names = _write_images(work / "images", colors)
        db_path = work / "database.db"
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "PINHOLE"
        reader.camera_params = f"{camera.fx},{camera.fy},{camera.cx + 0.5},{camera.cy + 0.5}"
        progress("features", 0, 3)
        pycolmap.extract_features(db_path, work / "images", image_names=names,
                                  camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                  extraction_options=extraction, device=pycolmap.Device.cpu)
        progress("match", 1, 3)
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = overlap
        pycolmap.match_sequential(db_path, matching_options=matching, pairing_options=pairing,
                                  device=pycolmap.Device.cpu)
        t1 = time.perf_counter()
        db = pycolmap.Database.open(db_path)
        try:
            n_pairs = db.num_verified_image_pairs()
            model = _known_pose_model(db, names, T_w_c)
        finally:
            db.close()
        report["sfm"] = {"verified_pairs": int(n_pairs), "overlap": overlap}
        if n_pairs == 0:
            raise SfmFailed("pycolmap found no verified matches between the frames")
        progress("triangulate", 2, 3)
        (work / "tri").mkdir()
        model = pycolmap.triangulate_points(model, db_path, work / "images", work / "tri", options=pipeline)
        route = "known_poses"
        known_err = float(model.compute_mean_reprojection_error()) if model.num_points3D() else float("inf")
        report["sfm"]["known_poses_points"] = int(model.num_points3D())
        report["sfm"]["known_poses_reprojection_error_px"] = known_err if np.isfinite(known_err) else None
        if model.num_points3D() >= MIN_POINTS and known_err <= MAX_REPROJECTION_PX:
            ba = pycolmap.BundleAdjustmentOptions()
            # The intrinsics come from CameraInfo; letting BA refine them from a
            # few hundred points of one pass bends the model (measured: 3 cm).
            ba.refine_focal_length = ba.refine_principal_point = ba.refine_extra_params = False
            # Poses too stay at the log: with one pass of a few hundred points a
            # pose-refining BA drifts along nearly free directions (measured:
            # median distance to the true surface 1.6 mm -> 16 mm after a Sim3
            # back onto the logged centres), so only the points are adjusted.
            ba.refine_rig_from_world = False
            ba.print_summary = False
            pycolmap.bundle_adjustment(model, ba)
            rms = _align(model, names, T_w_c, ransac=False)
        else:
            route = "incremental"
            (work / "inc").mkdir()
            inc = pipeline
            # Known intrinsics: refining them from one pass bends the model (measured: 11 deg).
            inc.ba_refine_focal_length = inc.ba_refine_principal_point = inc.ba_refine_extra_params = False
            inc.min_model_size = 3
            models = pycolmap.incremental_mapping(db_path, work / "images", work / "inc", inc)
            if not models:
                raise SfmFailed("incremental mapping built no model (too few matches)")
            model = max(models.values(), key=lambda m: m.num_reg_images())
            rms = _align(model, names, T_w_c, ransac=True)
        model.extract_colors_for_all_images(str(work / "images"))
        pts = model.points3D
        if len(pts) == 0:
            raise SfmFailed("no point was triangulated")
        xyz = np.array([p.xyz for p in pts.values()], dtype=np.float64)
        rgb = np.array([p.color for p in pts.values()], dtype=np.uint8)
        report["sfm"].update(route=route, registered=int(model.num_reg_images()), points=len(xyz),
                             alignment_rms_m=rms,
                             reprojection_error_px=float(model.compute_mean_reprojection_error()))
    progress("triangulate", 3, 3)
    report["timings_s"].update({"features_and_matching": t1 - t0, "sfm": time.perf_counter() - t0})
    return Cloud(xyz, rgb)
