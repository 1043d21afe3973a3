"""Settings for the whole suite, made before any test starts rclpy."""
import os

# Every test graph stays on loopback, even when run without install/setup.bash (which sets this).
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
