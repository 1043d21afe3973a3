# Every herb cell's claw_cell node (/claw_cell/claw_cell, /herb_2/claw_cell/claw_cell, ...).
/**/claw_cell:
  ros__parameters:
    # The simulated example cell takes unsigned scale checks, as its master takes unsigned orders.
    require_signatures: false
    # Nor does it keep a schedule of scale checks (0: none); a pharmacy's cell keeps the
    # default, a passing check at least every 24 h, without which the device does not serve.
    scale_check_interval_h: 0.0
    method: ours              # interpolation | least_squares | refinement (the paper's) | ours
    calibration_file: config/claw_calibration.json
    master_namespace: /master
    vision_service: find_grasp_region
    telemetry_hz: 5.0         # while it works
    idle_telemetry_hz: 1.0    # at rest
    recheck_period_s: 2.0     # how often a cell with herbs left on its pan weighs it again
    drawer_idle_close_s: 60.0 # a drawer whose herb gets no further packet for this long is closed
