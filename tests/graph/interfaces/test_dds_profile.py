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


# Two requests from a client whose response reader no service can match (it asks for
# TRANSIENT_LOCAL; a service's response writer offers VOLATILE): the server, one thread, takes the
# second only once it has given up sending the first answer, so the gap between the two callbacks
# is how long a service waits for a client's response reader.
SERVICE_WAIT = """
import threading, time
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger
server_ctx, client_ctx = Context(), Context()
rclpy.init(context=server_ctx)
rclpy.init(context=client_ctx)
server = rclpy.create_node("wait_server", context=server_ctx)
called = []
def answer(request, response):
    called.append(time.monotonic())
    return response
server.create_service(Trigger, "wait_check", answer)
executor = SingleThreadedExecutor(context=server_ctx)
executor.add_node(server)
spinner = threading.Thread(target=executor.spin)
spinner.start()
caller = rclpy.create_node("wait_client", context=client_ctx)
client = caller.create_client(Trigger, "wait_check", qos_profile=QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
time.sleep(2.0)  # discovery, which wait_for_service cannot confirm for a client that never matches
client.call_async(Trigger.Request())
client.call_async(Trigger.Request())
deadline = time.monotonic() + 20
while len(called) < 2 and time.monotonic() < deadline:
    time.sleep(0.01)
executor.shutdown()
spinner.join()
print(called[1] - called[0] if len(called) == 2 else "no second call")
"""


def test_a_service_of_the_cell_waits_seconds_for_a_clients_response_reader():
    out = subprocess.run([sys.executable, "-c", SERVICE_WAIT], env=graph_env(), capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    waited_s = float(out.stdout.strip().splitlines()[-1])
    assert 1.8 <= waited_s <= 3.0, f"a service waited {waited_s:.2f} s for its client (Fast DDS's default is 0.1 s)"


def test_a_profile_the_caller_names_wins(monkeypatch, tmp_path):
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE", raising=False)
    launcher = Launcher({}, tmp_path)
    assert launcher._env()["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(FASTDDS_PROFILES)
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", str(tmp_path / "site.xml"))
    assert launcher._env()["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(tmp_path / "site.xml")
