"""The vision node's reading of sensor_msgs (vision_node.node.image_array, intrinsics): a
rectified pair's focal length, principal point and baseline come from P (K is the raw image's;
they differ on a real, distorted camera), rows may be padded, and rgb8 reads as bgr8 does."""
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from sensor_msgs.msg import CameraInfo, Image

from sim_hardware.host_node import camera_info
from vision_node.node import image_array, image_qos, intrinsics


def test_the_simulated_cameras_info_reads_back_as_its_intrinsics():
    k = {"f": 600.0, "u0": 319.5, "v0": 239.5, "width": 640, "height": 480, "baseline_mm": 40.0}
    got = intrinsics(camera_info(k, "left", Time()), camera_info(k, "right", Time()))
    assert got.to_dict() == pytest.approx(k)


def test_a_real_calibrations_rectified_projection_is_used_not_the_raw_one():
    # A calibrated pair as stereo_image_proc publishes it: K of the raw image, P of the rectified.
    left, right = CameraInfo(width=640, height=480), CameraInfo(width=640, height=480)
    left.k = right.k = [612.3, 0.0, 331.8, 0.0, 611.9, 244.1, 0.0, 0.0, 1.0]
    left.p = [575.0, 0.0, 320.6, 0.0, 0.0, 575.0, 238.2, 0.0, 0.0, 0.0, 1.0, 0.0]
    right.p = [575.0, 0.0, 320.6, -575.0 * 0.040, 0.0, 575.0, 238.2, 0.0, 0.0, 0.0, 1.0, 0.0]
    got = intrinsics(left, right)
    assert (got.f, got.u0, got.v0, got.baseline_mm) == pytest.approx((575.0, 320.6, 238.2, 40.0))


def test_padded_rows_and_rgb8_read_as_the_same_bgr_pixels():
    rng = np.random.default_rng(5)
    bgr = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    padded = np.zeros((4, 5 * 3 + 4), np.uint8)  # 4 bytes of padding per row
    padded[:, :15] = bgr.reshape(4, 15)
    msg = Image(height=4, width=5, encoding="bgr8", step=19, data=padded.tobytes())
    np.testing.assert_array_equal(image_array(msg), bgr)
    rgb = Image(height=4, width=5, encoding="rgb8", step=15, data=bgr[:, :, ::-1].tobytes())
    np.testing.assert_array_equal(image_array(rgb), bgr)
    with pytest.raises(ValueError, match="mono8"):
        image_array(Image(height=4, width=5, encoding="mono8", step=5, data=bytes(20)))


def test_image_qos_names():
    assert image_qos("sensor_data").reliability != image_qos("reliable").reliability
    with pytest.raises(ValueError, match="best"):
        image_qos("best")
