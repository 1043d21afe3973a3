"""Where in an open drawer to grasp, from one stereo pair: the scan of herb paper §2.4-2.5 set in
the cell's geometry. Pure.

The search is kept to the open drawer's floor as the left camera sees it (and where the right
camera sees it too), the ROI is the claw's footprint at the bed's height, and the chosen ROI's
centre is triangulated, moved into the arm frame by the D-H chain (eq. 5), then into the world
by the platform position and into the drawer's own frame, where the claw is commanded.
"""
from dataclasses import dataclass

import numpy as np

from vision_node import grasp_finder, kinematics as kin, stereo
from vision_node.stereo import Intrinsics

BED_MM = 30.0  # assumption: the herb bed's surface about half the 60 mm drawer wall up, for the ROI scale


@dataclass
class Located:
    target: grasp_finder.GraspTarget
    x_mm: float  # grasp point in the drawer frame (front-left corner of the floor)
    y_mm: float
    bed_mm: float  # height of the bed surface there above the drawer floor


def locate(left: np.ndarray, right: np.ndarray, k: Intrinsics, platform_xyz, joints, slot: int,
           width_mm: float, breadth_mm: float, hsv_lo, hsv_hi, candidates: int = 1,
           avoid_xy=()) -> Located:
    """avoid_xy: drawer-frame points where the claw closed before; with candidates > 1 the ROI
    farthest from them is taken among the near-densest (untouched bed, not a crater's rim)."""
    drawer = kin.DrawerSlot(slot)
    camera_to_world = kin.camera_world(platform_xyz, joints)
    camera_height = camera_to_world[2, 3] - drawer.floor_z
    world_to_cam = np.linalg.inv(camera_to_world)
    w, l = kin.DRAWER_INNER
    corners = np.array([drawer.to_world((x, y, BED_MM)) for x in (0.0, w) for y in (0.0, l)])
    # The bed lies between the rim and the floor; the search runs 10 mm past the floor for the match's peak.
    depth_range = (camera_height - kin.DRAWER_RIM_MM, camera_height + 10.0)
    region = grasp_finder.image_region(corners, world_to_cam, k)
    # Only where the right camera sees the drawer too (its view is shifted by the disparity).
    shift = int(np.ceil(k.f * k.baseline_mm / depth_range[0])) - region[0]
    if shift > 0:
        region = (region[0] + shift, region[1], region[2] - shift, region[3])
    roi = grasp_finder.roi_pixels(width_mm, breadth_mm, camera_height - BED_MM, k)
    roi = (min(roi[0], region[2]), min(roi[1], region[3]))
    earlier = [drawer.to_world((x, y, BED_MM)) for x, y in avoid_xy]
    avoid = stereo.project(np.array(earlier), world_to_cam, k)[0] if earlier else ()
    target = grasp_finder.find_grasp(left, right, k, kin.camera_pose(*joints), hsv_lo, hsv_hi, roi,
                                     depth_range, region=region, candidates=candidates, avoid_px=avoid)
    p_world = (kin.base_world(platform_xyz) @ np.append(target.p_arm, 1.0))[:3]
    p = drawer.to_drawer(p_world)
    return Located(target, float(p[0]), float(p[1]), float(p[2]))
