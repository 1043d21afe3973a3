"""D-H chain of herb paper Table 1 against poses worked out by hand."""
import numpy as np
import pytest

from vision_node import kinematics as kin


def test_single_link_is_rz_tz_tx_rx():
    # alpha = 90, a = 10, d = 5, theta = 90: x1 = y0, y1 = z0, z1 = x0, origin at (0, 10, 5).
    A = kin.dh(90.0, 10.0, 5.0, 90.0)
    np.testing.assert_allclose(A, [[0, 0, 1, 0], [1, 0, 0, 10], [0, 1, 0, 5], [0, 0, 0, 1]], atol=1e-12)


def test_camera_pose_at_zero_joints_by_hand():
    # Links 1-3 stretched along x0 (a2 + a3 = 146) at height d1 = 50.6; link 4 moves the camera
    # 50 mm down (a4 along -z0) and 135 mm sideways (d4 along -y0); link 5 adds d5 = 12 along x0.
    E = kin.camera_pose(0.0, 0.0, 0.0)
    np.testing.assert_allclose(E[:3, 3], [158.0, -135.0, 0.6], atol=1e-9)
    np.testing.assert_allclose(E[:3, :3], [[0, 0, -1], [-1, 0, 0], [0, 1, 0]], atol=1e-12)


def test_work_posture_looks_straight_down():
    # theta1 = 90 turns the arm to +y: upper arm 107 along +y, forearm 39 up, camera offsets
    # d4 = 135 along +x, a4 = 50 along +y, d5 = 12 up; optical axis -z0.
    E = kin.camera_pose(*kin.WORK_JOINTS)
    np.testing.assert_allclose(E[:3, 3], [135.0, 157.0, 101.6], atol=1e-9)
    np.testing.assert_allclose(E[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(kin.claw_tip(*kin.WORK_JOINTS), [0.0, 107.0, 89.6 - kin.CLAW_TIP_MM], atol=1e-9)


@pytest.mark.parametrize("joints", [(30.0, 20.0, -110.0), (10.0, 50.0, -30.0), (-40.0, -20.0, 70.0)])
def test_eq4_rotation_is_table1_with_joints_2_3_reversed(joints):
    # The rotation printed in eq. 4, in the paper's C1, S1, C23, S23 shorthand.
    t1, t2, t3 = np.radians(joints)
    C1, S1, C23, S23 = np.cos(t1), np.sin(t1), np.cos(t2 + t3), np.sin(t2 + t3)
    printed = np.array([[-S1, -C1 * S23, -C1 * C23], [C1, -S1 * S23, -S1 * C23], [0, -C23, S23]])
    T = np.eye(4)
    for (alpha, a, d, fixed), theta in zip(kin.DH_TABLE, (joints[0], -joints[1], -joints[2], -90.0, 90.0)):
        T = T @ kin.dh(alpha, a, d, theta)
    np.testing.assert_allclose(T[:3, :3], printed, atol=1e-12)
    # The cell's chain (theta_5 = -90 deg, as Table 1 prints it) is that product turned half a
    # turn about the optical axis: image columns and rows point the other way.
    half_turn = np.diag([-1.0, -1.0, 1.0, 1.0])
    np.testing.assert_allclose(kin.camera_pose(joints[0], -joints[1], -joints[2]) @ half_turn, T, atol=1e-9)


def test_eq5_round_trip():
    E = kin.camera_pose(12.0, -7.0, 95.0)
    p = np.array([3.0, -4.0, 230.0])
    np.testing.assert_allclose(kin.to_camera(E, kin.to_arm(E, p)), p, atol=1e-9)


def test_cell_positions_fit_the_platform_stroke():
    for i in range(kin.N_SLOTS):
        slot = kin.DrawerSlot(i)
        for p in (kin.platform_for_scan(slot), kin.platform_for_tip(slot.handle(False)),
                  kin.platform_for_tip(slot.handle(True)), kin.platform_for_tip(slot.to_world((14, 20, 0)))):
            assert np.all(p >= 0) and np.all(p <= kin.PLATFORM_MAX_MM)
    np.testing.assert_allclose(kin.platform_for_tip(kin.PAN_XYZ) + kin.claw_tip(*kin.GRASP_JOINTS), kin.PAN_XYZ)
