/lift/lift:
  ros__parameters:
    shelves: 2
    profile: scurve
    telemetry_hz: 5.0         # while it works
    idle_telemetry_hz: 1.0    # at rest
    hold_timeout_s: 120.0
