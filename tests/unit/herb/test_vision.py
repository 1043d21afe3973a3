"""Grasp finder (herb paper §2.4-2.5) on synthetic masks and on rendered stereo pairs with ground truth.

Bounds, from rendered drawers of all six herbs: the ROI's stereo depth lies within 8 mm of the
true mean depth of the ROI (patch matching locks on the uppermost pieces, about 2 mm high on
average), its fill within 0.15 of the true herb coverage (drawer walls share some herbs' hues).
"""
import dataclasses

import numpy as np
import pytest

from sim_hardware.camera import StereoCamera
from sim_hardware.herbs import CLAW_BREADTH_MM, DRAWER_DEPTH_MM, DRAWER_L_MM, DRAWER_W_MM, HERBS, Drawer
from vision_node import grasp_finder as gf
from vision_node import kinematics as kin
from vision_node.stereo import Intrinsics


def test_densest_roi_finds_the_block():
    mask = np.zeros((100, 120), np.uint8)
    mask[40:60, 70:90] = 255
    roi, fill = gf.densest_roi(mask, 20, 20, 1)
    assert roi == (70, 40, 20, 20) and fill == 1.0


def test_densest_roi_tie_goes_to_first_in_scan_order():
    mask = np.zeros((100, 120), np.uint8)
    mask[60:80, 10:30] = 255  # lower left
    mask[10:30, 90:110] = 255  # upper right: first when scanning rows top to bottom
    roi, _ = gf.densest_roi(mask, 20, 20, 1)
    assert roi[:2] == (90, 10)


def test_ours_picks_the_dense_roi_away_from_earlier_grasps():
    mask = np.zeros((100, 200), np.uint8)
    mask[10:30, 20:40] = 255
    mask[60:80, 150:170] = 255
    assert [r[:2] for r, _ in gf.dense_rois(mask, 20, 20, 2, n=5)] == [(20, 10), (150, 60)]
    k = Intrinsics(f=600.0, u0=99.5, v0=49.5, width=200, height=100, baseline_mm=40.0)
    image = np.dstack([mask // 4, mask // 2, mask]).astype(np.uint8)  # orange where the mask is set
    target = gf.find_grasp(image, image, k, np.eye(4), (5, 100, 100), (30, 255, 255), (20, 20), (100.0, 1e6),
                           region=(0, 0, 200, 100), stride=2, candidates=5, avoid_px=[(30, 20)])
    assert target.roi[:2] == (150, 60)


def _scene(drawer, slot, seed):
    cam = StereoCamera(np.random.default_rng(seed))
    xyz = kin.platform_for_scan(slot)
    frame = cam.capture(xyz, kin.SCAN_JOINTS, slot, drawer, truth=True)
    k = Intrinsics.from_dict(frame.intrinsics)
    height = frame.camera_to_world[2, 3] - slot.floor_z
    depth_range = (height - DRAWER_DEPTH_MM, height + 10.0)
    corners = np.array([slot.to_world((x, y, 30.0)) for x in (0, DRAWER_W_MM) for y in (0, DRAWER_L_MM)])
    region = gf.image_region(corners, np.linalg.inv(frame.camera_to_world), k)
    shift = int(np.ceil(k.f * k.baseline_mm / depth_range[0])) - region[0]
    if shift > 0:
        region = (region[0] + shift, region[1], region[2] - shift, region[3])
    roi = gf.roi_pixels(60.0, CLAW_BREADTH_MM, height - 30.0, k)
    herb = drawer.herb
    target = gf.find_grasp(frame.left, frame.right, k, kin.camera_pose(*kin.SCAN_JOINTS), herb.hsv_lo, herb.hsv_hi,
                           roi, depth_range, region=region)
    p_drawer = slot.to_drawer((kin.base_world(xyz) @ np.append(target.p_arm, 1.0))[:3])
    return frame, target, p_drawer


def test_grasp_lands_on_the_only_heap():
    drawer = Drawer(HERBS["barbary_wolfberry"], 300.0, np.random.default_rng(1))
    p = drawer.pieces
    drawer.pieces = p.take((p.x > 70) & (p.x < 130) & (p.y > 20) & (p.y < 110))
    drawer._surface = None
    frame, target, p_drawer = _scene(drawer, kin.DrawerSlot(1), 2)
    assert 70 <= p_drawer[0] <= 130 and 20 + 25 <= p_drawer[1] <= 110 - 25
    assert target.fill > 0.9
    x, y, w, h = target.roi
    assert abs(target.depth_mm - frame.depth[y:y + h, x:x + w].mean()) < 8.0
    assert np.all(target.debug[y, x:x + w] == (255, 0, 0))  # the ROI drawn in blue
    # The located point lies on the ROI's centre ray (the focal length and principal point; this
    # holds at any depth), and is the true point there to within the depth error.
    uc, vc = x + (w - 1) / 2, y + (h - 1) / 2
    truth = frame.point_at(uc, vc)
    np.testing.assert_allclose(target.p_camera[:2], truth[:2] * target.depth_mm / truth[2], atol=1e-6)
    assert np.linalg.norm(target.p_camera - truth) < 10.0


@pytest.mark.parametrize("key", list(HERBS))
def test_rendered_drawer_depth_and_fill_against_truth(key):
    herb = HERBS[key]
    slot = kin.DrawerSlot(list(HERBS).index(key))
    drawer = Drawer(herb, herb.bulk_g_cm3 * DRAWER_W_MM * DRAWER_L_MM * 30 / 1000, np.random.default_rng(7))
    frame, target, p_drawer = _scene(drawer, slot, 8)
    x, y, w, h = target.roi
    assert abs(target.depth_mm - frame.depth[y:y + h, x:x + w].mean()) < 8.0
    assert abs(target.fill - frame.herb_mask[y:y + h, x:x + w].mean()) < 0.15
    # The target is inside the drawer, where the claw's jaws fit, and on the bed.
    assert CLAW_BREADTH_MM / 2 - 2 <= p_drawer[0] <= DRAWER_W_MM - CLAW_BREADTH_MM / 2 + 2
    assert 0 < p_drawer[2] < DRAWER_DEPTH_MM


def test_a_drawer_with_no_herb_in_view_is_a_failure_not_a_blind_grasp():
    """An HSV range that misses the herb (or an empty drawer) leaves no herb pixel: the densest
    ROI would be the first one scanned, near a corner, and the claw would grasp there blind."""
    drawer = Drawer(HERBS["barbary_wolfberry"], 300.0, np.random.default_rng(1))
    wrong = dataclasses.replace(drawer.herb, hsv_lo=(100, 200, 200), hsv_hi=(110, 255, 255))
    drawer.herb = wrong
    with pytest.raises(ValueError, match="no herb in view"):
        _scene(drawer, kin.DrawerSlot(1), 2)

