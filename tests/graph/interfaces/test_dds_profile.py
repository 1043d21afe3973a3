"""The Fast DDS settings every process of the cell gets (config/fastdds.xml)."""
import subprocess
import sys

from dispense_tools.launcher import FASTDDS_PROFILES, Launcher
from tests.ros_graph import graph_env

NODE_WITH_A_WRITER = """
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("profile_check")
node.create_publisher(String, "profile_check", 1)
node.destroy_node()
rclpy.try_shutdown()
print("up")
"""


def test_fast_dds_loads_the_cells_profile_without_complaint():
    env = graph_env()
    out = subprocess.run([sys.executable, "-c", NODE_WITH_A_WRITER], env=env, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "up", out.stderr
    assert "XMLPARSER" not in out.stderr, out.stderr  # Fast DDS reports a file it cannot parse so


def test_a_profile_the_caller_names_wins(monkeypatch, tmp_path):
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE", raising=False)
    launcher = Launcher({}, tmp_path)
    assert launcher._env()["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(FASTDDS_PROFILES)
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", str(tmp_path / "site.xml"))
    assert launcher._env()["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(tmp_path / "site.xml")
