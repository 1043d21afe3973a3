rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 3494409571
  starting_time:
    nanoseconds_since_epoch: 1798137838630313716
  message_count: 974
  topics_with_message_count:
    - topic_metadata:
        name: /diagnostics
        type: diagnostic_msgs/msg/DiagnosticArray
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
      message_count: 6
    - topic_metadata:
        name: /lift/bowl
        type: dispense_msgs/msg/BowlContents
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_e2e38fe0a7a5fe6d1adb75021ff5b3d65ef7dad9bf4f01d37cd53ec64d5ac6d9
      message_count: 0
    - topic_metadata:
        name: /lift/axis
        type: dispense_msgs/msg/AxisState
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_7fc2819dce473e75a23cbd2c40d4f6d3c24f464f41c28f362bdfc698f968f932
      message_count: 814
    - topic_metadata:
        name: /prescriptions
        type: dispense_msgs/msg/Prescription
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_b4327e4b06ee4737ebc5712a9adbd3b3a34f20cde1ac2663868413ad0f05b862
      message_count: 2
    - topic_metadata:
        name: /sim/ground_truth
        type: dispense_msgs/msg/SimTruth
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_131009a33e39de214db18f52b76356160487b7467c154ee75dbbdf7f7cc66595
      message_count: 0
    - topic_metadata:
        name: /lift/bring_bowl_to_shelf/_action/feedback
        type: dispense_msgs/action/BringBowlToShelf_FeedbackMessage
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_2ee5526c9f0132ecbee95cc517445584011b7ae51c1d0ba5a3e6ebc787e203a7
      message_count: 0
    - topic_metadata:
        name: /lift/bring_bowl_to_shelf/_action/status
        type: action_msgs/msg/GoalStatusArray
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e
      message_count: 0
    - topic_metadata:
        name: /shelf_1/axis
        type: dispense_msgs/msg/AxisState
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_7fc2819dce473e75a23cbd2c40d4f6d3c24f464f41c28f362bdfc698f968f932
      message_count: 60
    - topic_metadata:
        name: /shelf_1/dispense_from_gallipot/_action/feedback
        type: dispense_msgs/action/DispenseFromGallipot_FeedbackMessage
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_7d5b00f6ada712a01e208ed32cbf368fd83065213aeb003c32afab68dedd7bfc
      message_count: 0
    - topic_metadata:
        name: /shelf_1/dispense_from_gallipot/_action/status
        type: action_msgs/msg/GoalStatusArray
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e
      message_count: 0
    - topic_metadata:
        name: /shelf_1/weight
        type: dispense_msgs/msg/WeightReading
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_32517b0a3a383c7040617c723aa29145d36ea3d7821b9ab6e15221e1cf216565
      message_count: 30
    - topic_metadata:
        name: /bowl_exchanges
        type: dispense_msgs/msg/BowlExchange
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_c880c6aa0ad4477162c42755d336dc01be1704146c5cba95de9db1e63c404f4c
      message_count: 0
    - topic_metadata:
        name: /dose_records
        type: dispense_msgs/msg/DoseRecord
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_a23b1e1033839654e0e00c23c298b021c2476afbf1ca66ea7bcdeaa7edf9bd02
      message_count: 0
    - topic_metadata:
        name: /prescription_status
        type: dispense_msgs/msg/PrescriptionStatus
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_093a930607d790d933237d11467fc20df36b47ab7684dea3b1f83b83d8cc0b66
      message_count: 2
    - topic_metadata:
        name: /shelf_2/axis
        type: dispense_msgs/msg/AxisState
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_7fc2819dce473e75a23cbd2c40d4f6d3c24f464f41c28f362bdfc698f968f932
      message_count: 44
    - topic_metadata:
        name: /shelf_2/dispense_from_gallipot/_action/feedback
        type: dispense_msgs/action/DispenseFromGallipot_FeedbackMessage
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_7d5b00f6ada712a01e208ed32cbf368fd83065213aeb003c32afab68dedd7bfc
      message_count: 0
    - topic_metadata:
        name: /shelf_2/dispense_from_gallipot/_action/status
        type: action_msgs/msg/GoalStatusArray
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e
      message_count: 0
    - topic_metadata:
        name: /shelf_2/weight
        type: dispense_msgs/msg/WeightReading
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_32517b0a3a383c7040617c723aa29145d36ea3d7821b9ab6e15221e1cf216565
      message_count: 16
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - rejected_0.mcap
  files:
    - path: rejected_0.mcap
      starting_time:
        nanoseconds_since_epoch: 1798137838630313716
      duration:
        nanoseconds: 3494409571
      message_count: 974
  custom_data: ~
  ros_distro: jazzy
