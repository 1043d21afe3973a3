/master:
  ros__parameters:
    state_dir: runs/state
    claw_cell_namespace: /claw_cell
    controller: ours
    profile: scurve
    claw_method: ours
    spoon_capacity_g: 21.0
    granule_tolerance_g: 0.2
    herb_threshold_g: 2.0
    # Production: only orders signed by a trusted key (see config/keys/README.md).
    require_signatures: true
    trusted_keys: config/keys/trusted
    # Each granule prescription's bowl is taken away and confirmed before the next one pours.
    confirm_bowl_exchange: true
    # A patient's order of the same medicines within a day is accepted with a warning naming the first.
    repeat_window_h: 24.0
