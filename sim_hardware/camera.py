"""Binocular camera on the arm's third axis (herb paper §2.1, §2.5): renders the left and right
images of the open drawer from the camera pose the D-H chain (Table 1) gives for the current
joints and carriage position.

Pieces are drawn as filled polygons at their top surface in their herb's colour (painter's order,
lowest first), darkened when they lie below the surrounding bed (light from above reaches the
bottom of a crater less), on the drawer floor and walls. The pair is rectified: the right camera
is the left one moved by the baseline along the camera x axis.
"""
from dataclasses import dataclass

import cv2
import numpy as np

from sim_hardware.herbs import DRAWER_DEPTH_MM, DRAWER_L_MM, DRAWER_W_MM, FLOOR_BGR, HERBS, SURFACE_CELL_MM, Drawer
from vision_node import kinematics
from vision_node.stereo import Intrinsics

# assumption: a 640 x 480 binocular USB camera with a 56 deg horizontal field of view and 40 mm
# baseline (short enough that both images hold the whole drawer from the scan height); the paper
# gives no figures, only that f, u0, v0 come from a standard calibration [22].
DEFAULT_INTRINSICS = Intrinsics(f=600.0, u0=319.5, v0=239.5, width=640, height=480, baseline_mm=40.0)
WALL_BGR = (70, 110, 150)  # assumption: varnished wooden drawer walls
BACKGROUND_BGR = (40, 40, 40)  # below and around the drawer
PIXEL_NOISE = 2.0  # assumption: sensor noise, grey levels (1 sigma)
OCCLUSION_DEPTH_MM = 30.0  # assumption: a piece this far below the surrounding bed gets half the light
DARKEST_LIGHT = 0.3  # assumption: the light a piece deep in a crater still gets (scattered off the walls)
VISIBLE_LAYERS = 4  # assumption: pieces more layers than this under the surface cannot show through
_POLY_SIDES = 10
_BAND_MM = 2.0  # height band of one painter's batch (well under a piece's thickness)
_BRIGHTNESS_STEP = 0.04  # brightness quantum of a batch (below what the HSV ranges resolve)
_SHIFT = 4  # fixed-point bits for sub-pixel polygon vertices


@dataclass
class StereoFrame:
    left: np.ndarray  # BGR uint8
    right: np.ndarray
    intrinsics: dict  # Intrinsics.to_dict(), for CameraInfo
    camera_to_world: np.ndarray  # left camera frame -> world, 4 x 4
    depth: np.ndarray | None = None  # left camera z (mm) per pixel, ground truth, when asked
    herb_mask: np.ndarray | None = None  # left pixels showing a herb piece, ground truth, when asked

    def point_at(self, u: float, v: float) -> np.ndarray:
        """Ground-truth 3-D point (left camera frame, mm) seen at pixel (u, v); needs truth=True."""
        k = self.intrinsics
        z = float(self.depth[int(round(v)), int(round(u))])
        return np.array([(u - k["u0"]) * z / k["f"], (v - k["v0"]) * z / k["f"], z])


class StereoCamera:
    def __init__(self, rng: np.random.Generator, intrinsics: Intrinsics = DEFAULT_INTRINSICS):
        self.k = intrinsics
        self.rng = rng

    def capture(self, platform_xyz, joints, slot: kinematics.DrawerSlot | None, drawer: Drawer | None,
                truth: bool = False) -> StereoFrame:
        """Images of the scene: `drawer` lying open in `slot` (or nothing but the cell floor)."""
        left_to_world = kinematics.camera_world(platform_xyz, joints)
        right_to_world = left_to_world.copy()
        right_to_world[:3, 3] += left_to_world[:3, 0] * self.k.baseline_mm
        polygons = self._scene(slot, drawer) if slot is not None else []
        images = [self._render(np.linalg.inv(T), polygons) for T in (left_to_world, right_to_world)]
        frame = StereoFrame(images[0], images[1], self.k.to_dict(), left_to_world)
        if truth:
            frame.depth, frame.herb_mask = self._depth(np.linalg.inv(left_to_world), polygons)
        return frame

    # -- scene ---------------------------------------------------------------------------------
    def _scene(self, slot, drawer):
        """(world polygons K x 3, BGR colour, is_herb) in painter's order."""
        o = slot.origin()
        w, l, h = DRAWER_W_MM, DRAWER_L_MM, DRAWER_DEPTH_MM
        corners = np.array([[0, 0], [w, 0], [w, l], [0, l]], float)
        floor = np.c_[corners, np.zeros(4)] + o
        rim = np.c_[corners, np.full(4, h)] + o
        out = []
        for i in range(4):  # inner wall faces
            j = (i + 1) % 4
            out.append((np.array([floor[i], floor[j], rim[j], rim[i]]), WALL_BGR, False))
        out.append((floor, FLOOR_BGR, False))
        if drawer is not None and len(drawer.pieces):
            out.extend(self._pieces(drawer, o))
        return out

    def _pieces(self, drawer: Drawer, origin):
        """Piece outlines batched by height band and brightness level: one fillPoly call per batch,
        bands drawn from the lowest up (painter's order between bands)."""
        p = drawer.pieces
        top = p.z + p.thick / 2
        surface = drawer.surface()
        visible = top >= drawer.surface_at(p.x, p.y) - VISIBLE_LAYERS * np.median(p.thick)
        r = max(1, int(round(OCCLUSION_DEPTH_MM / SURFACE_CELL_MM)))
        around = cv2.dilate(surface, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
        ix = np.clip((p.x / SURFACE_CELL_MM).astype(int), 0, surface.shape[1] - 1)
        iy = np.clip((p.y / SURFACE_CELL_MM).astype(int), 0, surface.shape[0] - 1)
        light = np.clip(1 - 0.5 * (around[iy, ix] - top) / OCCLUSION_DEPTH_MM, DARKEST_LIGHT, 1.0)
        i = np.flatnonzero(visible)
        ang = np.linspace(0, 2 * np.pi, _POLY_SIDES, endpoint=False)
        c, s = np.cos(p.theta[i])[:, None], np.sin(p.theta[i])[:, None]
        ex, ey = 0.5 * p.length[i][:, None] * np.cos(ang), 0.5 * p.width[i][:, None] * np.sin(ang)
        pts = np.stack([p.x[i][:, None] + c * ex - s * ey, p.y[i][:, None] + s * ex + c * ey,
                        np.repeat(top[i][:, None], _POLY_SIDES, axis=1)], axis=-1) + origin
        brightness = np.clip(p.shade[i] * light[i], 0, 2)
        level = np.round(brightness / _BRIGHTNESS_STEP).astype(int)
        band = np.floor((top[i] - top[i].min()) / _BAND_MM).astype(int)
        base = np.array(HERBS[drawer.herb.key].colour_bgr, float)
        out = []
        for b in np.unique(band):
            for lv in np.unique(level[band == b]):
                sel = (band == b) & (level == lv)
                colour = tuple(float(v) for v in np.clip(base * lv * _BRIGHTNESS_STEP, 0, 255))
                out.append((pts[sel], colour, True))
        return out

    # -- rendering -----------------------------------------------------------------------------
    def _pixels(self, world_to_cam, pts):
        """Fixed-point pixel outlines (M x K x 2) of polygons (M x K x 3), or None behind the camera."""
        pts = pts.reshape(-1, pts.shape[-2], 3)
        pc = pts @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
        if np.any(pc[..., 2] <= 1.0):
            return None, pc
        uv = np.stack([self.k.f * pc[..., 0] / pc[..., 2] + self.k.u0,
                       self.k.f * pc[..., 1] / pc[..., 2] + self.k.v0], axis=-1)
        return np.round(uv * (1 << _SHIFT)).astype(np.int32), pc

    def _render(self, world_to_cam, polygons) -> np.ndarray:
        img = np.empty((self.k.height, self.k.width, 3), np.uint8)
        img[:] = BACKGROUND_BGR
        for pts, colour, _ in polygons:
            uv, _ = self._pixels(world_to_cam, pts)
            if uv is not None:
                cv2.fillPoly(img, list(uv), colour, lineType=cv2.LINE_AA, shift=_SHIFT)
        noisy = img.astype(np.float32) + self.rng.normal(0, PIXEL_NOISE, img.shape).astype(np.float32)
        return np.clip(noisy, 0, 255).astype(np.uint8)

    def _depth(self, world_to_cam, polygons):
        """Left-camera depth and herb mask in the same painter's order as the images."""
        depth = np.full((self.k.height, self.k.width), np.inf, np.float32)
        herb = np.zeros((self.k.height, self.k.width), np.uint8)
        for pts, _, is_herb in polygons:
            uv, pc = self._pixels(world_to_cam, pts)
            if uv is None:
                continue
            # Pieces lie nearly parallel to the image plane when scanning: one depth per outline.
            for outline, corners in zip(uv, pc):
                cv2.fillPoly(depth, [outline], float(corners[:, 2].mean()), shift=_SHIFT)
                cv2.fillPoly(herb, [outline], 1 if is_herb else 0, shift=_SHIFT)
        return depth, herb.astype(bool)
