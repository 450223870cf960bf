# Monocular ROV camera (1920x1080 colour, 30 Hz) behind a flat port, calibrated in water; body = cam0.
medium: water
cameras:
  - name: cam0
    width: 1920
    height: 1080
    fx: 1400.0
    fy: 1400.0
    cx: 959.5
    cy: 539.5
    dist: [-0.05, 0.02, 0.0, 0.0, 0.0]
    rate_hz: 30.0
    T_body_cam: [1, 0.0, 0.0, 0.0, 0.0, 1, 0.0, 0.0, 0.0, 0.0, 1, 0.0, 0.0, 0.0, 0.0, 1]
