# EuRoC MAV VI-sensor (V1 room), from the dataset's cam0/cam1/imu0 sensor.yaml; body = IMU frame.
medium: air
cameras:
  - name: cam0
    width: 752
    height: 480
    fx: 458.654
    fy: 457.296
    cx: 367.215
    cy: 248.375
    dist: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0]
    rate_hz: 20.0
    T_body_cam: [0.014865542982, -0.999880929698, 0.004140296794, -0.021640145497, 0.999557249008, 0.014967213325, 0.025715529948, -0.064676986768, -0.025774436697, 0.003756188358, 0.999660727178, 0.009810730589, 0.0, 0.0, 0.0, 1]
  - name: cam1
    width: 752
    height: 480
    fx: 457.587
    fy: 456.134
    cx: 379.999
    cy: 255.238
    dist: [-0.28368365, 0.07451284, -0.00010473, -3.555907e-05, 0.0]
    rate_hz: 20.0
    T_body_cam: [0.012555267089, -0.999755099723, 0.018223771455, -0.019843557956, 0.999598781151, 0.013011905182, 0.025158836312, 0.045368942502, -0.025389800892, 0.017900583825, 0.999517347078, 0.00786212447, 0.0, 0.0, 0.0, 1]
imu:
  kind: gyro_accel
  T_body_imu: [1, 0.0, 0.0, 0.0, 0.0, 1, 0.0, 0.0, 0.0, 0.0, 1, 0.0, 0.0, 0.0, 0.0, 1]
  rate_hz: 200.0
  time_offset_s: 0.0
  noise:
    gyro_noise_density_rad_s_sqrt_hz: 0.00016968
    gyro_random_walk_rad_s2_sqrt_hz: 1.9393e-05
    accel_noise_density_m_s2_sqrt_hz: 0.002
    accel_random_walk_m_s3_sqrt_hz: 0.003
    orientation_noise_rad: 0.0
