"""Recorder benchmark: how fast the bag writer and the recorder node take the cell's telemetry and
camera images, and how long a dose record takes from publish to fsync.

    python -m bench.recorder [--smoke]

1. Writer alone: CDR messages written straight to a BagWriter, with log times of a simulated cell
   (weight streams at the HX711's 80 SPS from ten shelves, a dose record per simulated second,
   which fsyncs); simulated device time and wall time are reported apart.
2. Recorder node: the Recorder node (rclpy, in this process) records what a publisher process
   sends over DDS, in three phases: small messages offered above the target rate ("stress"), the
   cell's own telemetry ("cell": what the default topic set records), and that with two cameras
   ("images"). Dose records (a sync topic) come at 5 Hz throughout; their publish-to-disk latency
   is the publisher's source timestamp to the moment write() returned after its fsync.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import print_table, write_results
from dispense_tools.bag import BagReader, BagWriter

SHELVES = 10  # assumption: the brief's ten-shelf cell (the powder paper built two, expandable)
WEIGHT_HZ = 80.0  # HX711 datasheet: 10/80 SPS; the fast rate
DOSE_HZ = 1.0  # assumption: one dose record per second, far busier than a real cell (~0.05 Hz)
NODE_DOSE_HZ = 5.0  # assumption: more dose records under load, for latency percentiles
TARGET_SMALL_MSGS_PER_S = 20_000  # the brief's target on these two cores
OFFERED_SMALL_MSGS_PER_S = 25_000  # above the target: recording all of it shows the node keeps up
CAMERAS = 2  # herb paper: a binocular stereo camera on the arm's third axis
CAMERA_HZ = 15.0  # assumption: the papers give no frame rate
IMAGE_SHAPE = (480, 640, 3)  # assumption: VGA rgb8; the papers give no resolution
SMALL_TYPE = "sensor_msgs/msg/Temperature"  # stands in for WeightReading: a header and 16 bytes
DOSE_TYPE = "diagnostic_msgs/msg/KeyValue"  # stands in for DoseRecord on the sync topic
IMAGE_TYPE = "sensor_msgs/msg/Image"
DOSE_TOPIC = "/dose_records"


def weight_topic(shelf: int) -> str:
    return f"/shelf_{shelf + 1}/weight"


def camera_topic(camera: int) -> str:
    return f"/camera/{'left' if camera == 0 else 'right'}/image_raw"


def camera_frame(rng: np.random.Generator):
    """A camera frame of noise: the worst case for chunk compression."""
    from sensor_msgs.msg import Image
    h, w, c = IMAGE_SHAPE
    return Image(height=h, width=w, encoding="rgb8", step=w * c,
                 data=rng.integers(0, 256, size=h * w * c, dtype=np.uint8).tobytes())


def small_cdr(shelf: int, value: float) -> bytes:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Temperature
    msg = Temperature(temperature=value, variance=0.0001)
    msg.header.frame_id = f"shelf_{shelf + 1}_spoon"
    return serialize_message(msg)


def percentile_ms(values_ns: list[int], q: float) -> float:
    return float(np.percentile(np.array(values_ns) / 1e6, q)) if values_ns else float("nan")


def per_s_over_span(messages: list[tuple[int, float]]) -> float:
    """Amount per second between the first and the last of (log time ns, amount) messages: all
    but the first one's amount over the time between them; nan for fewer than two."""
    messages = sorted(messages)
    span_s = (messages[-1][0] - messages[0][0]) / 1e9 if len(messages) > 1 else 0.0
    return sum(a for _, a in messages[1:]) / span_s if span_s > 0 else float("nan")


# -- 1. writer alone --------------------------------------------------------------------------

def bench_writer(workdir: Path, n_small: int, n_images: int) -> dict:
    from diagnostic_msgs.msg import KeyValue
    from rclpy.serialization import serialize_message
    rng = np.random.default_rng(1)
    small = [small_cdr(s, 12.34) for s in range(SHELVES)]
    dose = serialize_message(KeyValue(key="rx-1/0/0/0", value="12.31"))
    period_ns = int(1e9 / (WEIGHT_HZ * SHELVES))  # the ten interleaved 80 Hz streams
    dose_every = int(WEIGHT_HZ * SHELVES / DOSE_HZ)

    t0 = time.perf_counter()
    with BagWriter(workdir / "writer_small", sync_topics=[DOSE_TOPIC]) as writer:
        for s in range(SHELVES):
            writer.add_topic(weight_topic(s), SMALL_TYPE)
        writer.add_topic(DOSE_TOPIC, DOSE_TYPE)
        for i in range(n_small):
            writer.write(weight_topic(i % SHELVES), small[i % SHELVES], i * period_ns)
            if i % dose_every == dose_every - 1:
                writer.write(DOSE_TOPIC, dose, i * period_ns)
    small_wall = time.perf_counter() - t0
    small_payload = n_small * len(small[0])
    small_file = (workdir / "writer_small" / "writer_small_0.mcap").stat().st_size

    frames = [serialize_message(camera_frame(rng)) for _ in range(4)]
    frame_ns = int(1e9 / CAMERA_HZ)
    t0 = time.perf_counter()
    with BagWriter(workdir / "writer_images") as writer:
        for c in range(CAMERAS):
            writer.add_topic(camera_topic(c), IMAGE_TYPE)
        for i in range(n_images):
            writer.write(camera_topic(i % CAMERAS), frames[i % len(frames)], (i // CAMERAS) * frame_ns)
    image_wall = time.perf_counter() - t0
    return {
        "writer.small_msgs": n_small,
        "writer.small_msgs_per_s": n_small / small_wall,
        "writer.small_mb_per_s": small_payload / small_wall / 1e6,
        "writer.small_wall_s": small_wall,
        "writer.small_device_s": n_small * period_ns / 1e9,
        "writer.small_compression_ratio": small_payload / small_file,
        "writer.images": n_images,
        "writer.mb_per_s": n_images * len(frames[0]) / image_wall / 1e6,
        "writer.images_wall_s": image_wall,
        "writer.images_device_s": (n_images // CAMERAS) * frame_ns / 1e9,
    }


# -- 2. recorder node -------------------------------------------------------------------------

class TimedWriter(BagWriter):
    """Notes, for each dose record, its phase, its log time, how long after its publication the
    recorder took it, and how long after its publication write() returned (fsynced by then)."""

    def __init__(self, path, **kwargs):
        super().__init__(path, sync_topics=[DOSE_TOPIC], **kwargs)
        self.doses: list[tuple[str, int, int, int]] = []

    def write(self, topic, data, log_time_ns, publish_time_ns=None, sequence=0):
        super().write(topic, data, log_time_ns, publish_time_ns, sequence)
        if topic == DOSE_TOPIC:
            from diagnostic_msgs.msg import KeyValue
            from rclpy.serialization import deserialize_message
            phase = deserialize_message(data, KeyValue).key.split("-")[0]
            self.doses.append((phase, log_time_ns, log_time_ns - publish_time_ns, time.time_ns() - publish_time_ns))


# Small messages offered above the target; the cell's own telemetry load (what the default topic
# set records); the same with the two cameras.
PHASES = (("stress", OFFERED_SMALL_MSGS_PER_S, 0.0), ("cell", SHELVES * WEIGHT_HZ, 0.0),
          ("images", SHELVES * WEIGHT_HZ, CAMERAS * CAMERA_HZ))


def publish(spec: dict) -> None:
    """The publisher process: runs spec["phases"] and prints as JSON the counts it published, each
    phase's measured length (<phase>.span_s) and the size of its camera frame (image_bytes).

    Each phase starts with a dose record whose key names the phase."""
    import rclpy
    from diagnostic_msgs.msg import KeyValue
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image, Temperature

    rclpy.init()
    node = rclpy.create_node("bench_recorder_publisher")
    qos = QoSProfile(depth=1000)
    weights = [node.create_publisher(Temperature, weight_topic(s), qos) for s in range(SHELVES)]
    cameras = [node.create_publisher(Image, camera_topic(c), QoSProfile(depth=10)) for c in range(CAMERAS)]
    doses = node.create_publisher(KeyValue, DOSE_TOPIC, qos)
    everything = weights + cameras + [doses]
    deadline = time.monotonic() + 20
    while any(p.get_subscription_count() == 0 for p in everything):
        if time.monotonic() > deadline:
            raise SystemExit("recorder did not subscribe")
        time.sleep(0.05)
    time.sleep(0.5)  # let the recorder finish matching before the clock starts
    rng = np.random.default_rng(2)
    small = [small_cdr(s, 12.34) for s in range(SHELVES)]
    frame = serialize_message(camera_frame(rng))
    counts = {"image_bytes": len(frame)}
    for name, small_hz, image_hz in spec["phases"]:
        begin = time.monotonic()
        sent_small = sent_images = sent_doses = 0
        while (now := time.monotonic() - begin) < spec["duration_s"][name]:
            while sent_doses <= now * NODE_DOSE_HZ:
                doses.publish(serialize_message(KeyValue(key=f"{name}-{sent_doses}")))
                sent_doses += 1
            while sent_small < now * small_hz:
                weights[sent_small % SHELVES].publish(small[sent_small % SHELVES])
                sent_small += 1
            while sent_images < now * image_hz:
                cameras[sent_images % CAMERAS].publish(frame)
                sent_images += 1
            time.sleep(0.0005)
        counts.update({f"{name}.small": sent_small, f"{name}.images": sent_images, f"{name}.doses": sent_doses,
                       f"{name}.span_s": time.monotonic() - begin})
    for p in everything:  # reliable: the tail must be delivered before the process goes
        p.wait_for_all_acked(Duration(seconds=10))
    print(json.dumps(counts), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def bench_node(workdir: Path, duration_s: dict[str, float]) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from dispense_tools.recorder import Recorder, TopicSelector

    os.environ["ROS_DOMAIN_ID"] = str(50 + os.getpid() % 40)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    spec = {"phases": PHASES, "duration_s": duration_s}
    rclpy.init()
    writer = TimedWriter(workdir / "node")
    recorder = Recorder(writer, TopicSelector(["/shelf_*/weight", "/camera/*/image_raw", DOSE_TOPIC]))
    executor = SingleThreadedExecutor()
    executor.add_node(recorder)
    publisher = subprocess.Popen([sys.executable, "-m", "bench.recorder", "--publish", json.dumps(spec)],
                                 stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        deadline = time.monotonic() + 30 + sum(duration_s.values())
        cpu0, wall0 = time.process_time(), time.perf_counter()
        while publisher.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for _ in range(20):  # what is still queued
            executor.spin_once(timeout_sec=0.05)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    finally:
        if publisher.poll() is None:
            publisher.kill()
        published = json.loads(publisher.communicate(timeout=10)[0] or "{}")
        executor.shutdown()
        recorder.destroy_node()
        writer.close()
        rclpy.shutdown()
    assert published, "the publisher did not finish"

    # Phases split at the log time of their first dose record. Recorded rates are over the span
    # between a phase's first and last recorded message; offered ones are what the publisher
    # sent over the time it measured on the phase.
    starts = {}
    for phase, log_time, _, _ in writer.doses:
        starts.setdefault(phase, log_time)
    stress_small, images = [], []
    for m in BagReader(workdir / "node").messages():
        if m.topic.endswith("/weight") and starts["stress"] <= m.log_time_ns < starts["cell"]:
            stress_small.append((m.log_time_ns, 1))
        elif m.topic.endswith("/image_raw"):
            images.append((m.log_time_ns, len(m.data)))
    counts = BagReader(workdir / "node").message_counts
    recorded = {kind: sum(n for t, n in counts.items() if t.endswith(suffix))
                for kind, suffix in (("small", "/weight"), ("images", "/image_raw"), ("doses", DOSE_TOPIC))}
    offered = {kind: sum(published[f"{phase}.{kind}"] for phase, _, _ in PHASES) for kind in recorded}
    figures = {
        "node.small_msgs_per_s": per_s_over_span(stress_small),
        "node.offered_small_msgs_per_s": published["stress.small"] / published["stress.span_s"],
        "node.mb_per_s": per_s_over_span(images) / 1e6,
        "node.offered_mb_per_s": published["images.images"] * published["image_bytes"] / published["images.span_s"] / 1e6,
        "node.wall_s": wall,
        "node.recorder_cpu_s": cpu,
    }
    for kind in recorded:
        figures[f"node.{kind}_recorded"] = recorded[kind]
        figures[f"node.{kind}_loss_fraction"] = 1 - recorded[kind] / offered[kind]
    for phase, _, _ in PHASES:
        doses = [(taken, on_disk) for p, _, taken, on_disk in writer.doses if p == phase]
        on_disk = [d for _, d in doses]
        figures[f"node.{phase}.doses"] = len(doses)
        figures[f"node.{phase}.publish_to_disk_p50_ms"] = percentile_ms(on_disk, 50)
        figures[f"node.{phase}.publish_to_disk_p99_ms"] = percentile_ms(on_disk, 99)
        figures[f"node.{phase}.publish_to_disk_max_ms"] = percentile_ms(on_disk, 100)
        figures[f"node.{phase}.publish_to_callback_p99_ms"] = percentile_ms([t for t, _ in doses], 99)
        figures[f"node.{phase}.callback_to_disk_p99_ms"] = percentile_ms([d - t for t, d in doses], 99)
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--smoke", action="store_true", help="tiny fast run for CI")
    parser.add_argument("--publish", help=argparse.SUPPRESS)  # internal: the publisher process
    args = parser.parse_args()
    if args.publish:
        publish(json.loads(args.publish))
        return
    wall0 = time.perf_counter()
    load_before = os.getloadavg()[0]  # the two cores are shared: context for every figure below
    with tempfile.TemporaryDirectory(prefix="bench_recorder_") as tmp:
        workdir = Path(tmp)
        figures = bench_writer(workdir, 20_000 if args.smoke else 200_000, 20 if args.smoke else 300)
        figures.update(bench_node(workdir, {"stress": 1.0, "cell": 0.6, "images": 0.6} if args.smoke
                                  else {"stress": 6.0, "cell": 6.0, "images": 6.0}))
    figures.update({
        "small_msgs_per_s": figures["node.small_msgs_per_s"],
        "small_msgs_per_s.measured": "recorder node (rclpy, one executor thread) recording DDS traffic "
                                     "from a publisher process offering node.offered_small_msgs_per_s "
                                     "(a lower bound of its capacity), over the span between the stress "
                                     "phase's first and last recorded message; writer alone under writer.*",
        "mb_per_s": figures["node.mb_per_s"],
        "mb_per_s.measured": "recorder node, 640x480 rgb8 noise frames from two cameras at 15 Hz beside the "
                             "weight streams, over the span between its first and last recorded frame "
                             "(node.offered_mb_per_s: what was sent); writer alone under writer.mb_per_s",
        "publish_to_disk_p50_ms": figures["node.cell.publish_to_disk_p50_ms"],
        "publish_to_disk_p99_ms": figures["node.cell.publish_to_disk_p99_ms"],
        "publish_to_disk_p99_ms.measured": "dose records (5 Hz) through the recorder node beside the cell's "
                                           "telemetry (10 x 80 Hz weights); node.images.* adds two cameras, "
                                           "node.stress.* 25 000 msgs/s",
        "target.small_msgs_per_s": TARGET_SMALL_MSGS_PER_S,
        "smoke": args.smoke,
        "bench_wall_s": time.perf_counter() - wall0,
        "host.load_avg_1min_before": load_before,
        "host.load_avg_1min_after": os.getloadavg()[0],
    })
    print_table("Recorder: writer alone (simulated cell time vs wall time)",
                ["figure", "paper", "target", "ours"], [
                    ["small msgs/s (wall)", "n/a", TARGET_SMALL_MSGS_PER_S, round(figures["writer.small_msgs_per_s"])],
                    ["small msgs: device s / wall s", "n/a", "", f"{figures['writer.small_device_s']:.1f} / "
                                                                 f"{figures['writer.small_wall_s']:.2f}"],
                    ["small-stream compression ratio", "n/a", "", figures["writer.small_compression_ratio"]],
                    ["image MB/s (wall)", "n/a", "", figures["writer.mb_per_s"]],
                    ["images: device s / wall s", "n/a", "", f"{figures['writer.images_device_s']:.1f} / "
                                                             f"{figures['writer.images_wall_s']:.2f}"],
                ])
    rows = [
        ["small msgs/s recorded (stress)", "n/a", TARGET_SMALL_MSGS_PER_S, round(figures["node.small_msgs_per_s"])],
        ["  offered msgs/s (sent over the publisher's phase time)", "", "", round(figures["node.offered_small_msgs_per_s"])],
        ["image MB/s recorded", "n/a", "", figures["node.mb_per_s"]],
        ["  offered MB/s (sent over the publisher's phase time)", "", "", figures["node.offered_mb_per_s"]],
    ]
    rows += [[f"lost fraction: {kind}", "", 0, figures[f"node.{kind}_loss_fraction"]]
             for kind in ("small", "images", "doses")]
    rows += [[f"dose publish->fsync p50 / p99 / max ms, {phase}", "n/a", "",
              f"{figures[f'node.{phase}.publish_to_disk_p50_ms']:.2f} / "
              f"{figures[f'node.{phase}.publish_to_disk_p99_ms']:.2f} / "
              f"{figures[f'node.{phase}.publish_to_disk_max_ms']:.2f}"] for phase, _, _ in PHASES]
    rows += [[f"  p99 ms publish->callback (DDS) / callback->fsync (recorder), {phase}", "", "",
              f"{figures[f'node.{phase}.publish_to_callback_p99_ms']:.2f} / "
              f"{figures[f'node.{phase}.callback_to_disk_p99_ms']:.2f}"] for phase, _, _ in PHASES]
    rows.append(["recorder CPU s / wall s", "", "", f"{figures['node.recorder_cpu_s']:.2f} / {figures['node.wall_s']:.2f}"])
    print_table("Recorder node over DDS (wall time only)", ["figure", "paper", "target", "ours"], rows)
    print(f"\nhost load average (1 min) before / after: {load_before:.2f} / {figures['host.load_avg_1min_after']:.2f}"
          f" on {os.cpu_count()} cores")
    print(f"wrote {write_results('recorder', figures)}")


if __name__ == "__main__":
    main()
