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
  </profiles>
</dds>
