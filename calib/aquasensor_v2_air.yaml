# AQUASENSOR V2 stereo colour rig (Bumblebee-like, 12 cm baseline), calibrated in air.
# Body frame = the 3-DOF orientation sensor's frame: x forward, y left, z up; cameras look down.
medium: air
cameras:
  - name: cam0
    width: 1024
    height: 768
    fx: 812.0
    fy: 812.3
    cx: 511.5
    cy: 383.5
    dist: [-0.36, 0.16, 0.0001, 0.0001, -0.03]
    rate_hz: 15.0
    T_body_cam: [0.0, -1, 0.0, 0.08, -1, 0.0, 0.0, 0.06, 0.0, 0.0, -1, -0.04, 0.0, 0.0, 0.0, 1]
  - name: cam1
    width: 1024
    height: 768
    fx: 812.8
    fy: 812.6
    cx: 513.2
    cy: 382.4
    dist: [-0.36, 0.16, 0.0001, 0.0001, -0.03]
    rate_hz: 15.0
    T_body_cam: [0.00099699767, -0.999997500003, 0.002001495332, 0.08, -0.999995000006, -0.001002997663, -0.002998993001, -0.06, 0.003000992999, -0.001998495335, -0.999993500008, -0.04, 0.0, 0.0, 0.0, 1]
imu:
  kind: orientation
  T_body_imu: [1, 0.0, 0.0, 0.0, 0.0, 1, 0.0, 0.0, 0.0, 0.0, 1, 0.0, 0.0, 0.0, 0.0, 1]
  rate_hz: 100.0
  time_offset_s: 0.0
  noise:
    gyro_noise_density_rad_s_sqrt_hz: 0.0
    gyro_random_walk_rad_s2_sqrt_hz: 0.0
    accel_noise_density_m_s2_sqrt_hz: 0.0
    accel_random_walk_m_s3_sqrt_hz: 0.0
    orientation_noise_rad: 0.00436332
