# Every herb cell's vision node (/claw_cell/vision, /herb_2/claw_cell/vision, ...).
/**/vision:
  ros__parameters:
    camera_namespace: stereo          # /claw_cell/stereo/{left,right}/image_raw
    capture_service: stereo/capture   # the simulated camera renders on request; empty for a streaming camera
    claw_breadth_mm: 28.0
    image_timeout_s: 10.0
