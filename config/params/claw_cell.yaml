# Every herb cell's claw_cell node (/claw_cell/claw_cell, /herb_2/claw_cell/claw_cell, ...).
/**/claw_cell:
  ros__parameters:
    # The simulated example cell takes unsigned scale checks, as its master takes unsigned orders.
    require_signatures: false
    method: ours              # interpolation | least_squares | refinement (the paper's) | ours
    calibration_file: config/claw_calibration.json
    master_namespace: /master
    vision_service: find_grasp_region
    telemetry_hz: 5.0         # while it works
    idle_telemetry_hz: 1.0    # at rest
    recheck_period_s: 2.0     # how often a cell with herbs left on its pan weighs it again
    drawer_idle_close_s: 60.0 # a drawer whose herb gets no further packet for this long is closed
