"""The whole perception path in one call: a frame in, a typed `PipelineResult` out.

Stages (one module each): input preparation (`pipeline.fusion`: valid depth, Eq. 1, workspace mask),
segmentation (`pipeline.segment`), mask filtering (`pipeline.filtering`, Alg. 1), suction grasping
(`pipeline.normals` + `pipeline.grasping`, Alg. 2's candidates and Eq. 2's terms) and classification
(`pipeline.classify`), which runs in a thread pool in parallel with filtering and grasping, as the paper
says. The result is then ranked (`pipeline.ranking.rank`: SP_opt per object and the target T under the
weights); a weight change re-ranks the same result without running the pipeline again.

Timings (milliseconds, wall clock): "segmentation" includes input preparation and the image-space
normals (computed once, shared by the geometric or learned segmenter and Alg. 2); "grasping" is Alg. 2 and
Eq. 2 with its filtered cloud;
"classification" is the classifier's own time in its worker threads (it overlaps filtering and
grasping); "total" is the whole call.

Threads: `Pipeline.run` and `Pipeline.regrasp` may be called from any one thread at a time (the
application's controller or a worker); calls must not overlap on one instance. The classification
pool's threads only ever run `Classifier.classify`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import numpy.typing as npt

from core.config import CellConfig, GraspConfig
from core.errors import FrameError
from core.frame import Frame
from pipeline.classify import Classifier, Label, make_classifier
from pipeline.filtering import filter_masks, occluded_fractions, overhangs, wall_gaps
from pipeline.fusion import PreparedInput, fill_holes, prepare
from pipeline.grasping import GraspScene, grasp_objects
from pipeline.normals import estimate_normals, rotate_normals, scale_for, smoothed_cloud
from pipeline.result import Candidates, ObjectResult, PipelineResult
from pipeline.segment import ReusesNormals, Segmenter, make_segmenter


class Pipeline:
    """Seg2Grasp's perception pipeline for one cell configuration.

    `segmenter` and `classifier` default to the backends `cfg` names (the segmenter is built only when
    a frame needs segmenting, so `run(frame, masks)` works without segmentation weights).
    """

    def __init__(
        self,
        cfg: CellConfig,
        segmenter: Segmenter | None = None,
        classifier: Classifier | None = None,
    ) -> None:
        self.cfg = cfg
        self._segmenter = segmenter
        base_dir = Path(cfg.source).parent if cfg.source else None
        self.classifier = classifier if classifier is not None else make_classifier(cfg, base_dir)
        self._threads = max(1, int(cfg.classification.threads))
        self._pool = ThreadPoolExecutor(max_workers=self._threads, thread_name_prefix="classify")

    @property
    def segmenter(self) -> Segmenter:
        if self._segmenter is None:
            self._segmenter = make_segmenter(self.cfg)
        return self._segmenter

    def close(self) -> None:
        """Stop the classification threads."""
        self._pool.shutdown(wait=True)

    def __enter__(self) -> Pipeline:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run(self, frame: Frame, masks: npt.NDArray[np.integer] | None = None) -> PipelineResult:
        """Frame -> masks, Alg. 1 planes, Alg. 2 candidates with their terms, labels and stage timings (the
        choice of SP_opt and of the target T is `pipeline.ranking.rank`'s).

        `masks`: instance ids (H, W), 0 = background, to use instead of the segmenter; object ids are then
        the mask ids. Raises FrameError when their shape differs from the frame's.
        """
        cfg = self.cfg
        t0 = time.perf_counter()
        frame_age_s = _frame_age_s(frame)
        frame = self._filled(frame)
        prep = prepare(frame, cfg.workspace)
        spacing, smooth = scale_for(prep.depth, prep.valid)
        normals_cam, normal_ok = estimate_normals(prep.depth, prep.valid, frame.intrinsics, spacing, smooth)
        if masks is None:
            labels = self._segment(frame, prep, normals_cam, normal_ok)
        else:
            if masks.shape != frame.shape:
                raise FrameError(
                    f"masks are {masks.shape[1]}x{masks.shape[0]} but the frame is "
                    f"{frame.shape[1]}x{frame.shape[0]} (W x H)"
                )
            labels = np.array(masks, np.uint16)  # a copy: the result's arrays are read-only
        ids = [int(i) for i in np.unique(labels) if i != 0]
        object_masks = {i: labels == i for i in ids}
        t_seg = time.perf_counter()

        futures = self._classify_async(frame, [object_masks[i] for i in ids], prep.points)

        planes = filter_masks(prep.points_camera, prep.valid, labels, frame.intrinsics, cfg.filtering)
        t_filter = time.perf_counter()

        rot, trans = _result_transform(frame)
        scene = GraspScene(
            points=prep.points,
            points_camera=smoothed_cloud(prep.depth, prep.valid, frame.intrinsics, smooth),
            normals_camera=normals_cam,
            normal_ok=normal_ok,
            labels=labels,
            intrinsics=frame.intrinsics,
            T_camera_result=_camera_from_result(frame),
            up=_up(frame),
            workspace_applies=prep.workspace_applies,
        )
        height = prep.points @ scene.up.astype(np.float32)
        occluded = occluded_fractions(labels, height, prep.valid)
        gaps = (  # only for the preference that reads them: not on every frame of the default cell
            wall_gaps(labels, prep.points, prep.valid, cfg.workspace)
            if prep.workspace_applies and cfg.filtering.wall_clearance_m > 0
            else {}
        )
        overhung = (  # likewise only for its preference
            overhangs(labels, height, prep.valid, prep.depth, frame.intrinsics.fx)
            if cfg.filtering.max_overhang < 1.0
            else {}
        )
        geometry = {i: planes[i] for i in ids if planes.get(i) is not None}
        centroids = {i: rot @ p.centroid + trans for i, p in geometry.items()}
        candidates = _candidates(scene, centroids, cfg.grasp, cfg)
        t_grasp = time.perf_counter()

        labels_out, t_classify = _gather(futures, len(ids))
        objects = []
        for i, lab in zip(ids, labels_out, strict=True):
            plane = geometry.get(i)
            objects.append(
                ObjectResult(
                    id=i,
                    mask=object_masks[i],
                    centroid=centroids[i] if plane is not None else np.zeros(3),
                    plane_normal=rot @ plane.normal if plane is not None else np.zeros(3),
                    plane_area_m2=plane.area_m2 if plane is not None else 0.0,
                    candidates=candidates.get(i, Candidates.empty()),
                    unusable=None if plane is not None else "fewer than 3 depth readings on the mask",
                    label=lab.label,
                    label_confidence=float(lab.confidence),
                    top_k=tuple(lab.top_k),
                    occluded=occluded.get(i, 0.0),
                    wall_gap_m=gaps.get(i, math.inf),
                    overhang=overhung.get(i, 0.0),
                )
            )
        t_end = time.perf_counter()

        return PipelineResult(
            coordinates="world" if frame.T_world_camera is not None else "camera",
            objects=tuple(objects),
            source=str(frame.meta.get("source", "")),
            frame_age_s=frame_age_s,
            target_rule=cfg.filtering.target_rule,
            hold_tilt_deg=cfg.filtering.hold_tilt_deg,
            wall_clearance_m=cfg.filtering.wall_clearance_m,
            max_overhang=cfg.filtering.max_overhang,
            timings_ms={
                "segmentation": (t_seg - t0) * 1e3,
                "filtering": (t_filter - t_seg) * 1e3,
                "grasping": (t_grasp - t_filter) * 1e3,
                "classification": t_classify * 1e3,
                "total": (t_end - t0) * 1e3,
            },
            camera_position=trans.copy(),
            up=scene.up,
            masks=labels,
            points=prep.points,
            normals=rotate_normals(normals_cam, rot if frame.T_world_camera is not None else None),
            normal_ok=normal_ok,
            workspace_mask=prep.workspace,
            grasp_scene=scene,
        )

    def segment(self, frame: Frame) -> npt.NDArray[np.uint16]:
        """The segmentation stage alone, as `run` does it: instance ids (H, W), 0 = background. Used to
        teach the classifier the masks it will be shown (`sim.teaching`). Same thread rule as `run`."""
        frame = self._filled(frame)
        prep = prepare(frame, self.cfg.workspace)
        spacing, smooth = scale_for(prep.depth, prep.valid)
        normals_cam, normal_ok = estimate_normals(prep.depth, prep.valid, frame.intrinsics, spacing, smooth)
        return self._segment(frame, prep, normals_cam, normal_ok)

    def _filled(self, frame: Frame) -> Frame:
        """The frame every stage reads: with `camera.fill_holes_px`, a copy whose depth holes on continuous
        surfaces are filled (`pipeline.fusion.fill_holes`); else the frame itself."""
        window = self.cfg.camera.fill_holes_px
        if window < 2:
            return frame
        depth = fill_holes(frame.depth, window, self.cfg.segmentation.depth_jump_m)
        return dataclasses.replace(frame, depth=depth)

    def _segment(
        self,
        frame: Frame,
        prep: PreparedInput,
        normals_cam: npt.NDArray[np.float32],
        normal_ok: npt.NDArray[np.bool_],
    ) -> npt.NDArray[np.uint16]:
        seg = self.segmenter
        if isinstance(seg, ReusesNormals):
            ids_image = seg.segment_reusing_normals(
                frame, prep.fused, prep.valid, prep.workspace, prep.points_camera, normals_cam, normal_ok
            )
        else:
            ids_image = seg.segment(frame, prep.fused, prep.valid, prep.workspace)
        return np.asarray(ids_image, np.uint16)

    def regrasp(self, frame: Frame, result: PipelineResult, grasp_cfg: GraspConfig) -> PipelineResult:
        """Alg. 2 again on the frozen frame with new grasp parameters (cup radius, phi, psi, delta, stride),
        reusing the result's cloud, normals, masks, Alg. 1 planes and labels. Returns a new result
        (the given one is not changed); its "grasping" and "total" timings are the regrasp's own.

        `frame` must be the frame `result` came from (its intrinsics and pose project the cup disc).
        """
        if (
            result.points is None
            or result.normals is None
            or result.normal_ok is None
            or result.masks is None
        ):
            raise ValueError("regrasp needs a result produced by Pipeline.run (cloud, normals and masks)")
        t0 = time.perf_counter()
        scene = result.grasp_scene
        if not isinstance(scene, GraspScene):
            t_cr = _camera_from_result(frame)
            rot = t_cr[:3, :3].astype(np.float32)
            valid = np.any(result.points != 0, axis=-1)
            depth = np.where(valid, (result.points @ rot[2] + np.float32(t_cr[2, 3])), 0).astype(np.float32)
            scene = GraspScene(
                points=result.points,
                points_camera=smoothed_cloud(depth, valid, frame.intrinsics, scale_for(depth, valid)[1]),
                normals_camera=rotate_normals(result.normals, rot),
                normal_ok=result.normal_ok,
                labels=result.masks,
                intrinsics=frame.intrinsics,
                T_camera_result=t_cr,
                up=result.up,
                workspace_applies=result.coordinates == "world",
            )
        centroids = {o.id: o.centroid for o in result.objects if o.plane_area_m2 > 0}
        candidates = _candidates(scene, centroids, grasp_cfg, self.cfg)
        objects = tuple(
            dataclasses.replace(o, candidates=candidates[o.id]) if o.id in candidates else o
            for o in result.objects
        )
        ms = (time.perf_counter() - t0) * 1e3
        return dataclasses.replace(
            result, objects=objects, timings_ms={**result.timings_ms, "grasping": ms, "total": ms}
        )

    def _classify_async(
        self, frame: Frame, masks: list[npt.NDArray[np.bool_]], points: npt.NDArray[np.float32]
    ) -> list[Future[tuple[list[Label], float]]]:
        """Split the masks over the pool's threads; each future gives (labels, seconds)."""
        if not masks:
            return []
        chunks = np.array_split(np.arange(len(masks)), min(len(masks), self._threads))

        def work(idx: npt.NDArray[np.intp]) -> tuple[list[Label], float]:
            t = time.perf_counter()
            out = self.classifier.classify(frame, [masks[i] for i in idx], points)
            return list(out), time.perf_counter() - t

        return [self._pool.submit(work, c) for c in chunks if len(c)]


def _candidates(
    scene: GraspScene, centroids: dict[int, npt.NDArray[np.float64]], grasp_cfg: GraspConfig, cfg: CellConfig
) -> dict[int, Candidates]:
    """Alg. 2's candidates of every object with a plane (id -> centroid C_i in result coordinates)."""
    return grasp_objects(scene, centroids, grasp_cfg, cfg.workspace) if centroids else {}


def _gather(futures: list[Future[tuple[list[Label], float]]], n: int) -> tuple[list[Label], float]:
    labels: list[Label] = []
    seconds = 0.0
    for f in futures:
        out, s = f.result()
        labels.extend(out)
        seconds = max(seconds, s)
    if len(labels) != n:
        raise RuntimeError(f"the classifier returned {len(labels)} labels for {n} masks")
    return labels, seconds


def _result_transform(frame: Frame) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Rotation (3, 3) and translation (3,) from the camera frame to result coordinates."""
    if frame.T_world_camera is None:
        return np.eye(3), np.zeros(3)
    t = np.asarray(frame.T_world_camera, np.float64)
    return t[:3, :3], t[:3, 3]


def _camera_from_result(frame: Frame) -> npt.NDArray[np.float64]:
    if frame.T_world_camera is None:
        return np.eye(4)
    return np.linalg.inv(np.asarray(frame.T_world_camera, np.float64))


def _up(frame: Frame) -> npt.NDArray[np.float64]:
    """World +z, or toward the camera (camera -z) without a pose."""
    return np.array([0.0, 0.0, 1.0]) if frame.T_world_camera is not None else np.array([0.0, 0.0, -1.0])


def _frame_age_s(frame: Frame) -> float | None:
    """Seconds since this host received `frame` (`meta["received_monotonic"]`, this process's monotonic
    clock), or None when the frame does not say (a frame read from disk)."""
    received = frame.meta.get("received_monotonic")
    if not isinstance(received, int | float):
        return None
    return time.monotonic() - float(received)
