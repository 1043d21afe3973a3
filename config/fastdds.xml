<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS (the default RMW of ROS 2 Jazzy) settings for the cell's processes; the launcher
  points FASTRTPS_DEFAULT_PROFILES_FILE here unless it is already set. Other RMWs ignore it.

  A reliable writer whose sample lost a fragment on the way resends it only when a reader
  answers the writer's next heartbeat with a NACK, and Fast DDS's default heartbeat period is
  3 s. A stereo pair is two 0.9 MB images, many fragments each; on the 2-core machine some pairs
  lost one, and the vision node got them 0.6 to 2.8 wall s after the camera had published them.
  At 60x simulated time that was 35 to 170 simulated seconds per vision call, 750 to 1 540 of a
  demo's herb order. With a 50 ms period the slowest of 48 calls took 0.27 wall s
  (docs/performance.md, where the cell's idle CPU is measured with this file in place).

  A service (and an action's goal, cancel and result services) sends its answer only to a client
  whose response reader its response writer has matched, and waits for that match no longer than
  the writer's max_blocking_time, 100 ms by default; past it the answer is dropped ("failed to
  send response (timeout): client will not receive response") and the client waits in vain. A
  client that calls as soon as it sees the service (every `dispense` command, `ros2 service
  call`) can be that quick: on the loaded 2-core machine a fault test's call to
  /sim/inject_fault was lost so. Rclpy has no knob for it; rmw_fastrtps gives response writers
  the profile named "service" in place of the default one (so it names the heartbeat again). The wait ends as soon as the match does; only a client that can never match costs
  the whole 2 s (tests/graph/interfaces/test_dds_profile.py measures it).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="cell_default_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>50000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
    <data_writer profile_name="service">
      <qos>
        <reliability>
          <max_blocking_time>
            <sec>2</sec>
            <nanosec>0</nanosec>
          </max_blocking_time>
        </reliability>
      </qos>
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>50000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
