# AQUASENSOR V1.0 trinocular rig (L-shaped: cam1 beside cam0, cam2 below it), calibrated in water.
# Extrinsics map each sensor into the body (IMU) frame: x forward, y left, z up; cameras look down.
medium: water
cameras:
  - name: cam0
    width: 640
    height: 480
    fx: 580.0
    fy: 580.4
    cx: 319.5
    cy: 239.5
    dist: [-0.06, 0.03, 0.0003, -0.0002, 0.0]
    rate_hz: 30.0
    T_body_cam: [0.0, -1, 0.0, 0.05, -1, 0.0, 0.0, 0.0, 0.0, 0.0, -1, -0.03, 0.0, 0.0, 0.0, 1]
  - name: cam1
    width: 640
    height: 480
    fx: 581.5
    fy: 581.1
    cx: 322.1
    cy: 238.2
    dist: [-0.06, 0.03, 0.0003, -0.0002, 0.0]
    rate_hz: 30.0
    T_body_cam: [-0.002987969561, -0.999987500064, 0.004008959288, 0.05, -0.999977500114, 0.003011969439, 0.005993939031, -0.1, -0.00600593897, -0.003990959379, -0.999974000132, -0.03, 0.0, 0.0, 0.0, 1]
  - name: cam2
    width: 640
    height: 480
    fx: 578.8
    fy: 579.1
    cx: 317.4
    cy: 241.3
    dist: [-0.06, 0.03, 0.0003, -0.0002, 0.0]
    rate_hz: 30.0
    T_body_cam: [0.004007466636, -0.999979500085, -0.004993958358, -0.05, -0.999987500052, -0.003992466698, -0.003009974958, 0.0, 0.002989975042, 0.005005958308, -0.999983000071, -0.03, 0.0, 0.0, 0.0, 1]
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
