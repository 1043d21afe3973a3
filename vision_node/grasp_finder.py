"""Where to grasp: the image processing of herb paper §2.4 and the stereopsis of §2.5.

Blur, keep the pixels inside the herb's HSV range, binarise, slide an ROI the size of the claw's
footprint over the image from left to right and top to bottom (Fig. 6(a)), and take the ROI
holding the most herb pixels (the first one in scan order on a tie). The ROI centre is then
located in 3-D by the disparity of the ROI patch between the left and right images and moved into
the arm frame with E (eqs. 4-5). Pure OpenCV / numpy.
"""
from dataclasses import dataclass

import cv2
import numpy as np

from vision_node import kinematics, stereo
from vision_node.stereo import Intrinsics

BLUR_KSIZE = 5  # assumption: removes sensor noise without merging neighbouring pieces


class NoHerbInView(ValueError):
    """None of the herb's colour range is in view: the drawer is empty, or the range is wrong.
    The vision node answers it as FindGraspRegion.no_herb_in_view, which the claw cell takes for
    a drawer run empty (claw_cell_node.packets.vision_error)."""


@dataclass
class GraspTarget:
    roi: tuple[int, int, int, int]  # x, y, w, h in left-image pixels
    fill: float  # fraction of the ROI kept by the HSV filter
    disparity_px: float
    match_score: float  # normalised cross-correlation at the disparity peak
    depth_mm: float  # camera z of the ROI centre
    p_camera: np.ndarray  # ROI centre in the left camera frame
    p_arm: np.ndarray  # in the arm base frame (eq. 5)
    debug: np.ndarray  # left image with the ROI (blue) and the target (red)


def herb_mask(bgr: np.ndarray, hsv_lo, hsv_hi) -> np.ndarray:
    """Blur, HSV filter and binarise: 255 where the colour is in range, 0 elsewhere."""
    blurred = cv2.GaussianBlur(bgr, (BLUR_KSIZE, BLUR_KSIZE), 0)
    hsv = cv2.cvtColor(blurred, cv2.COLOR_BGR2HSV)
    lo, hi = np.array(hsv_lo, np.uint8), np.array(hsv_hi, np.uint8)
    if lo[0] <= hi[0]:
        return cv2.inRange(hsv, lo, hi)
    # A hue range across red's wrap-around (e.g. 170..10).
    return cv2.inRange(hsv, lo, np.array([179, hi[1], hi[2]], np.uint8)) | \
        cv2.inRange(hsv, np.array([0, lo[1], lo[2]], np.uint8), hi)


def _roi_counts(mask, roi_w, roi_h, stride, region):
    rx, ry, rw, rh = region if region is not None else (0, 0, mask.shape[1], mask.shape[0])
    if roi_w > rw or roi_h > rh:
        raise ValueError("ROI larger than the search region")
    integral = cv2.integral((mask > 0).astype(np.uint8))
    # Fig. 6's steps of `stride` from the region's start; up to stride - 1 px at the far edges
    # are not a position of their own.
    ys = np.arange(ry, ry + rh - roi_h + 1, stride)
    xs = np.arange(rx, rx + rw - roi_w + 1, stride)
    Y, X = np.meshgrid(ys, xs, indexing="ij")
    counts = integral[Y + roi_h, X + roi_w] - integral[Y, X + roi_w] - integral[Y + roi_h, X] + integral[Y, X]
    return X, Y, counts


def densest_roi(mask: np.ndarray, roi_w: int, roi_h: int, stride: int,
                region: tuple[int, int, int, int] | None = None) -> tuple[tuple[int, int, int, int], float]:
    """Scan ROI positions left to right, top to bottom (Fig. 6(a)) inside `region` (x, y, w, h; the
    whole image by default); return the ROI with the most kept pixels and its fill fraction."""
    X, Y, counts = _roi_counts(mask, roi_w, roi_h, stride, region)
    i = int(np.argmax(counts))  # row-major: the first maximum in scan order
    return (int(X.flat[i]), int(Y.flat[i]), roi_w, roi_h), float(counts.flat[i]) / (roi_w * roi_h)


def dense_rois(mask: np.ndarray, roi_w: int, roi_h: int, stride: int, region=None, n: int = 5,
               min_fill_ratio: float = 0.97) -> list[tuple[tuple[int, int, int, int], float]]:
    """Up to `n` non-overlapping ROIs, densest first, whose fill is within `min_fill_ratio` of the
    densest (ties kept in scan order)."""
    X, Y, counts = _roi_counts(mask, roi_w, roi_h, stride, region)
    order = np.argsort(-counts.ravel(), kind="stable")
    best = counts.flat[order[0]]
    out: list = []
    for i in order:
        if counts.flat[i] < min_fill_ratio * best or len(out) == n:
            break
        x, y = int(X.flat[i]), int(Y.flat[i])
        if all(abs(x - r[0]) >= roi_w or abs(y - r[1]) >= roi_h for r, _ in out):
            out.append(((x, y, roi_w, roi_h), float(counts.flat[i]) / (roi_w * roi_h)))
    return out


def roi_pixels(width_mm: float, breadth_mm: float, depth_mm: float, k: Intrinsics) -> tuple[int, int]:
    """ROI size (columns, rows) of the claw footprint seen at `depth_mm`. When scanning, image
    columns run along the drawer's x (the claw's breadth) and rows along its y (the opening)."""
    scale = k.f / depth_mm
    return max(2, int(round(breadth_mm * scale))), max(2, int(round(width_mm * scale)))


def image_region(corners_world, world_to_camera: np.ndarray, k: Intrinsics,
                 margin_px: int = 0) -> tuple[int, int, int, int]:
    """Bounding box (x, y, w, h), inside the image, of world points seen by the left camera, e.g.
    the drawer's inner floor corners lifted to the bed surface: the ROI scan stays in the drawer."""
    uv, _ = stereo.project(corners_world, world_to_camera, k)
    x0, y0 = np.ceil(uv.min(axis=0)).astype(int) + margin_px
    x1, y1 = np.floor(uv.max(axis=0)).astype(int) - margin_px
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, k.width - 1), min(y1, k.height - 1)
    return int(x0), int(y0), int(x1 - x0 + 1), int(y1 - y0 + 1)


def find_grasp(left: np.ndarray, right: np.ndarray, k: Intrinsics, camera_to_arm: np.ndarray,
               hsv_lo, hsv_hi, roi_size: tuple[int, int], depth_range_mm: tuple[float, float],
               region: tuple[int, int, int, int] | None = None, stride: int = 4,
               candidates: int = 1, avoid_px=()) -> GraspTarget:
    """The densest ROI of the left image and its 3-D centre in camera and arm frames.

    candidates=1 is the paper's choice (the densest ROI, first in scan order). With more, ours
    takes, among that many near-densest non-overlapping ROIs, the one whose centre lies farthest
    from the pixels `avoid_px` (where the claw closed before): untouched bed rather than the rim
    of an earlier crater, where shoved pieces pile up loosely."""
    mask = herb_mask(left, hsv_lo, hsv_hi)
    if candidates > 1:
        rois = dense_rois(mask, roi_size[0], roi_size[1], stride, region, n=candidates)
    else:
        rois = [densest_roi(mask, roi_size[0], roi_size[1], stride, region)]
    avoid = np.asarray(avoid_px, float).reshape(-1, 2)
    if len(rois) > 1 and len(avoid):
        def clearance(r):
            centre = np.array([r[0][0] + r[0][2] / 2, r[0][1] + r[0][3] / 2])
            return np.min(np.linalg.norm(avoid - centre, axis=1))
        rois = [max(rois, key=clearance)]
    roi, fill = rois[0]
    if fill <= 0:
        raise NoHerbInView("no herb in view: the drawer is empty, or its HSV range does not match the herb")
    gl = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY)
    gr = cv2.cvtColor(right, cv2.COLOR_BGR2GRAY)
    min_disp = int(np.floor(stereo.disparity_from_depth(depth_range_mm[1], k)))
    max_disp = int(np.ceil(stereo.disparity_from_depth(depth_range_mm[0], k)))
    disparity, score = stereo.match_disparity(gl, gr, roi, min_disp, max_disp)
    depth = stereo.depth_from_disparity(disparity, k)
    uc, vc = roi[0] + (roi[2] - 1) / 2, roi[1] + (roi[3] - 1) / 2
    p_cam = stereo.pixel_to_camera(uc, vc, depth, k)
    debug = left.copy()
    cv2.rectangle(debug, (roi[0], roi[1]), (roi[0] + roi[2] - 1, roi[1] + roi[3] - 1), (255, 0, 0), 2)
    cv2.circle(debug, (int(round(uc)), int(round(vc))), 6, (0, 0, 255), 2)
    return GraspTarget(roi, fill, disparity, score, depth, p_cam, kinematics.to_arm(camera_to_arm, p_cam), debug)
