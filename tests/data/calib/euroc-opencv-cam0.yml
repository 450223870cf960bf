%YAML 1.2
---
image_width: 752
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 458.654, 0., 367.21499999999997, 0., 457.29599999999999,
       248.375, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -0.28340810999999999, 0.073959070000000002,
       0.00019358999999999999, 1.7618711400000001e-05, 0. ]
