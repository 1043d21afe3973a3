/shelf_1/shelf_weigher:
  ros__parameters:
    shelf: 1
    slots: 5
    # The simulated example cell takes unsigned scale checks, as its master takes unsigned orders.
    require_signatures: false
    # Nor does it keep a schedule of scale checks (0: none); a pharmacy's cell keeps the
    # default, a passing check at least every 24 h, without which the device does not serve.
    scale_check_interval_h: 0.0
    controller: ours        # ours (coarse/fine with learned in-flight) | paper (constant speed)
    profile: scurve         # scurve (powder paper eqs. 6-11) | trapezoid
    sample_rate_sps: 80     # HX711: 10 or 80
    telemetry_hz: 10.0        # while it works
    idle_telemetry_hz: 1.0    # at rest
    lift_namespace: /lift
