"""The `frcnn` detector: scan -> occupancy bitmap -> region network (Faster R-CNN) ->
CNN classifier on each region -> face pose from the scan points in the region."""
from __future__ import annotations

import logging
import time

import numpy as np

from pallet_bench.detection import Detection
from pallet_bench.errors import require
from pallet_bench.pallet import FACE_800
from pallet_bench.scan import Scan
from pallet_bench.segments import (behind_costs, behind_offsets, inner_row_cost, is_full_circle, probe_hits,
                                   sort_by_x)

from . import weights as wfile
from .anchors import face_box
from .config import Arch, FrcnnConfig
from .pose import fit_face, in_box, points_in_box

AHEAD_RADIUS = 0.06   # a return this close to a block's place counts (`segments.inner_row_cost`'s default)

log = logging.getLogger("pallet_bench.frcnn")


def build_networks(arch: Arch):
    from .classifier import build_classifier
    from .region_net import build_region_network

    return build_region_network(arch), build_classifier(arch.classifier, arch.crop, arch.members)


class FrcnnDetector:
    def __init__(self, config: FrcnnConfig):
        self.config = config
        self.torch = require("torch", "frcnn", "the frcnn detector")
        require("torchvision", "frcnn", "the frcnn detector")
        path = wfile.Path(config.weights) if config.weights else wfile.shipped_path(config.config)
        if not config.weights and not path.is_file():
            raise wfile.WeightsError(f"{path}: no shipped weights for config '{config.config}'; "
                                     f"train some with `pallet-bench train --detector frcnn` and pass --set weights=FILE")
        data = wfile.load(path)
        self.meta = data["meta"]
        self.arch = Arch.from_meta(self.meta.get("arch", {}))
        self.grid = self.arch.grid_obj
        self.region, self.classifier = build_networks(self.arch)
        self.fine = None
        try:
            self.region.load_state_dict(data["region"])
            self.classifier.load_state_dict(data["classifier"])
            if self.arch.fine:
                from .fine import build_fine

                self.fine = build_fine(self.arch.fine)
                self.fine.load_state_dict(data["fine"])
                self.fine.eval()
        except (RuntimeError, KeyError) as exc:
            raise wfile.WeightsError(f"{path}: weights do not fit the '{self.arch.name}' networks "
                                     f"({str(exc).splitlines()[0][:120]})") from None
        self.region.eval()
        self.classifier.eval()
        self.weights_path = str(path)
        self.weights_sha256 = wfile.sha256(path)
        if config.threads:
            self.torch.set_num_threads(config.threads)
        self._warned: set[str] = set()
        self._pose_source = None
        # every face hypothesis, inner rows and (for `lines`) rows with nothing behind
        # included: which of them is a pallet is this detector's call (its networks, then
        # its two checks), not the classical reporting rule or costs. (`pose=icp` keeps
        # icp's own costs of the pallet behind the face, part of its score since the
        # seventh stop; it was measured that way.)
        if config.pose == "lines":
            from pallet_bench_lines.detector import LinesConfig, LinesDetector

            self._pose_source = LinesDetector(LinesConfig(inner_view=False, w_inner_empty=0.0, w_no_inner=0.0))
        elif config.pose == "icp":
            from pallet_bench_icp.detector import ICPConfig, ICPDetector

            self._pose_source = ICPDetector(ICPConfig(inner_view=False))

    # --- field notes: the weights know what they were trained for; say so once when input leaves it
    def _warn_once(self, key: str, msg: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning("frcnn: %s (weights %s)", msg, self.meta.get("trained_for", {}).get("note", ""))

    def _check_geometry(self, scan: Scan) -> None:
        tf = self.meta.get("trained_for") or {}
        inc = tf.get("angle_increment")
        if inc and abs(scan.angle_increment - inc) > 0.3 * inc:
            self._warn_once("res", f"scan resolution {np.degrees(scan.angle_increment):.3f} deg differs from the "
                                   f"{np.degrees(inc):.3f} deg the weights were trained on")
        fov = tf.get("fov")
        if fov and scan.fov > fov + np.radians(1.0):
            self._warn_once("fov", f"scan field of view {np.degrees(scan.fov):.1f} deg exceeds the trained "
                                   f"{np.degrees(fov):.1f} deg")

    def _check_range(self, det: Detection) -> None:
        r = (self.meta.get("trained_for") or {}).get("face_range_m")
        if r and np.hypot(det.x, det.y) > r[1] + 0.25:
            self._warn_once("range", f"a pallet at {np.hypot(det.x, det.y):.2f} m lies beyond the "
                                     f"{r[1]:.2f} m the weights were trained for")

    def bitmap(self, points: np.ndarray):
        img = self.grid.render(points, value=1, dtype=np.float32)
        return self.torch.from_numpy(img)[None]

    def regions(self, img):
        """(boxes (K, 4) pixels, classifier scores (K,)) of the region network's regions in bitmap `img`."""
        with self.torch.inference_mode():
            boxes = self.region([img])[0]["boxes"].numpy().astype(np.float64)
        return boxes, self.classify(img, boxes)

    def classify(self, img, boxes: np.ndarray) -> np.ndarray:
        """The classifier's scores (K,) of boxes (K, 4) in bitmap `img`."""
        from .classifier import crop_regions

        if not len(boxes):
            return np.zeros(0)
        with self.torch.inference_mode():
            crops = crop_regions(img, self.torch.from_numpy(boxes.astype(np.float32)), self.arch.crop)
            return self.torch.softmax(self.classifier(crops), 1)[:, 1].numpy().astype(np.float64)

    def fine_scores(self, points: np.ndarray, faces) -> np.ndarray:
        """The fine stage's probability of "pallet face" for each face hypothesis (K,)."""
        from .fine import face_images

        if not len(faces):
            return np.zeros(0)
        with self.torch.inference_mode():
            x = self.torch.from_numpy(face_images(points, faces))
            return self.torch.softmax(self.fine(x), 1)[:, 1].numpy().astype(np.float64)

    @staticmethod
    def _fitted(faces) -> tuple[list[int], np.ndarray, np.ndarray]:
        """Which faces have a fitted pose with a yaw, their centres (F, 2) and unit
        directions along them (F, 2): what both geometric checks probe from."""
        fitted = [k for k, f in enumerate(faces) if f is not None and f[2] is not None]
        pose = np.array([faces[k][:3] for k in fitted], np.float64).reshape(-1, 3)
        return fitted, pose[:, :2], np.stack([-np.sin(pose[:, 2]), np.cos(pose[:, 2])], axis=1)

    @staticmethod
    def _inner_rows(points: np.ndarray, faces, by_x=None) -> np.ndarray:
        """(K,) True where a fitted face has a row of blocks in front of two or more of its
        blocks (`segments.inner_row_cost`, the classical detectors' `ahead` feature).
        `by_x`: `sort_by_x(points)`, where the caller has it."""
        out = np.zeros(len(faces), bool)
        fitted, c, along = FrcnnDetector._fitted(faces)
        if fitted and len(points):
            out[fitted] = inner_row_cost(points, c, along, FACE_800, AHEAD_RADIUS, by_x) > 0
        return out

    @staticmethod
    def _nothing_behind(scan: Scan, points: np.ndarray, faces, by_x=None) -> np.ndarray:
        """(K,) True where a fitted face lacks the pallet behind it: an inner row's place
        seen empty, or no return at any place of the inner and back rows
        (`segments.behind_costs`, the classical detectors' costs)."""
        out = np.zeros(len(faces), bool)
        fitted, c, along = FrcnnDetector._fitted(faces)
        if fitted and len(points):
            hit, qx, qy = probe_hits(sort_by_x(points) if by_x is None else by_x, c, along,
                                     behind_offsets(FACE_800), AHEAD_RADIUS)
            empty, none = behind_costs(hit, qx, qy, scan.ranges.astype(np.float64), scan.angle_min,
                                       scan.angle_increment, is_full_circle(scan), AHEAD_RADIUS)
            out[fitted] = (empty > 0) | (none > 0)
        return out

    def _hypotheses(self, scan: Scan) -> list[Detection]:
        """The `pose` detector's face hypotheses scoring >= pose_min_score (none for `pose=fit`)."""
        if self._pose_source is None:
            return []
        return [h for h in self._pose_source.detect(scan)
                if h.score >= self.config.pose_min_score and h.yaw is not None]

    def _inside(self, boxes: np.ndarray, hyps: list[Detection]) -> np.ndarray:
        """(K, M) True where hypothesis m lies inside box k grown by pose_box_pad_px."""
        if not hyps or not len(boxes):
            return np.zeros((len(boxes), len(hyps)), bool)
        rc = self.grid.to_pixel(np.array([(h.x, h.y) for h in hyps], np.float64))
        return np.stack([in_box(rc, box, self.config.pose_box_pad_px) for box in boxes])

    def _best_hypothesis_per_box(self, boxes: np.ndarray, hyps: list[Detection], inside=None) -> np.ndarray:
        """(K,) the index in `hyps` of the best-scored hypothesis inside each box, -1 where
        none is. `inside`: `_inside`'s answer, where the caller has it."""
        inside = self._inside(boxes, hyps) if inside is None else inside
        if not inside.size:
            return np.full(len(boxes), -1)
        hs = np.array([h.score for h in hyps])
        return np.where(inside.any(1), np.argmax(np.where(inside, hs, -np.inf), axis=1), -1)

    def _poses(self, points: np.ndarray, boxes: np.ndarray, hyps: list[Detection], index=None) -> list:
        """Each region's face (x, y, yaw) or None: the best of `hyps` (`_hypotheses`) inside
        the box when there is one, else the fit of its points. `index`: `_best_hypothesis_per_box`'
        answer, where the caller has it."""
        index = self._best_hypothesis_per_box(boxes, hyps) if index is None else index
        return [(hyps[i].x, hyps[i].y, hyps[i].yaw) if i >= 0 else fit_face(points_in_box(points, self.grid, box))
                for box, i in zip(boxes, index)]

    def _face_boxes(self, hyps: list[Detection]) -> np.ndarray:
        """(M, 4) the box of each hypothesis' face line, as the region network was trained to draw it."""
        return np.array([face_box(self.grid, (h.x, h.y, h.yaw), self.arch.box_margin_m) for h in hyps],
                        np.float64).reshape(-1, 4)

    def _with_line_regions(self, img, points: np.ndarray, boxes: np.ndarray, scores: np.ndarray,
                           hyps: list[Detection]):
        """(boxes, scores, faces) of the region network's regions and of the hypotheses that
        lie in none of their boxes (`line_regions`), each of those a region of its own,
        scored by the classifier and posed as the hypothesis. With `line_rescore`, of the
        regions one hypothesis poses the best-scored stays, with the higher of its score and
        that of the hypothesis' box. Regions below score_min are dropped after both."""
        inside = self._inside(boxes, hyps)           # every region's box, whatever its score
        index = self._best_hypothesis_per_box(boxes, hyps, inside)
        lonely = np.flatnonzero(~inside.any(axis=0))
        if self.config.line_rescore and (index >= 0).any():
            # one region per hypothesis (the best-scored of those it poses), rescored: else
            # every box around one face would take the face's score, duplicates that cost AP
            used = np.unique(index[index >= 0])
            best = np.array([np.flatnonzero(index == i)[np.argmax(scores[index == i])] for i in used])
            kept = np.concatenate([np.flatnonzero(index < 0), best])
            kept.sort()
            boxes, scores, index = boxes[kept], scores[kept].copy(), index[kept]
            posed = np.flatnonzero(index >= 0)
            own = self.classify(img, self._face_boxes([hyps[i] for i in index[posed]]))
            scores[posed] = np.maximum(scores[posed], own)
        lonely_boxes = self._face_boxes([hyps[i] for i in lonely])
        boxes = np.concatenate([boxes, lonely_boxes])
        scores = np.concatenate([scores, self.classify(img, lonely_boxes)])
        index = np.concatenate([index, lonely])
        keep = scores >= self.config.score_min
        return boxes[keep], scores[keep], self._poses(points, boxes[keep], hyps, index[keep])

    def detect_timed(self, scan: Scan) -> tuple[list[Detection], dict[str, float]]:
        """Detections and the seconds spent per stage (bitmap, networks, pose, fine)."""
        t0 = time.perf_counter()
        self._check_geometry(scan)
        points = scan.points()
        img = self.bitmap(points)
        t1 = time.perf_counter()
        boxes, scores = self.regions(img)
        t2 = time.perf_counter()
        keep = scores >= self.config.score_min
        hyps = self._hypotheses(scan) if keep.any() or self.config.line_regions else []
        if self.config.line_regions and hyps:
            boxes, scores, faces = self._with_line_regions(img, points, boxes, scores, hyps)
        else:
            boxes, scores = boxes[keep], scores[keep]
            faces = self._poses(points, boxes, hyps)
        t3 = time.perf_counter()
        if self.fine is not None:
            # The 1 cm look decides where a face pose was fitted; a region without one keeps its score.
            fitted = [k for k, f in enumerate(faces) if f is not None]
            scores = scores.copy()
            scores[fitted] = self.fine_scores(points, [faces[k] for k in fitted])
        # both checks probe the same points: sorted once
        by_x = sort_by_x(points) if len(points) and (self.config.ahead_veto or self.config.behind_veto) else None
        if self.config.ahead_veto:
            scores = scores * ~self._inner_rows(points, faces, by_x)
        if self.config.behind_veto:
            scores = scores * np.where(self._nothing_behind(scan, points, faces, by_x), self.config.behind_scale, 1.0)
        t4 = time.perf_counter()
        out = []
        for box, s, face in zip(boxes, scores, faces):
            if s < self.config.score_min:
                continue
            if face is None:  # too few points to fit a line: the box centre, no yaw
                cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
                x, y = self.grid.to_metre(np.array([cy, cx]))
                det = Detection(float(s), float(x), float(y), None, tuple(float(v) for v in box))
            else:
                det = Detection(float(s), face[0], face[1], face[2], tuple(float(v) for v in box))
            self._check_range(det)
            out.append(det)
        out.sort(key=lambda d: -d.score)
        return out, {"bitmap": t1 - t0, "networks": t2 - t1, "pose": t3 - t2, "fine": t4 - t3}

    def detect(self, scan: Scan) -> list[Detection]:
        return self.detect_timed(scan)[0]
