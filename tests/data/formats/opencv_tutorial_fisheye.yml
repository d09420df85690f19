%YAML:1.0
---
calibration_time: "Mon Mar  4 10:12:41 2024"
nr_of_frames: 3
image_width: 1280
image_height: 720
board_width: 9
board_height: 6
square_size: 25.
fix_aspect_ratio: 1.
flags: 14
fisheye_model: 1
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 4.5318e+02, 0., 6.4172e+02, 0., 4.5318e+02, 3.5894e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 4
   cols: 1
   dt: d
   data: [ -2.1937e-02, 5.1206e-02, -4.7741e-02, 1.3264e-02 ]
avg_reprojection_error: 3.1e-01
per_view_reprojection_errors: !!opencv-matrix
   rows: 3
   cols: 1
   dt: f
   data: [ 2.9e-01, 3.2e-01, 3.1e-01 ]
extrinsic_parameters: !!opencv-matrix
   rows: 3
   cols: 6
   dt: d
   data: [ 0.12, -0.31, 0.05, -98.1, -61.2, 402.3, -0.22, 0.19, 0.02, -110.4, -55.0, 455.1,
       0.05, 0.41, -0.11, -60.2, -70.3, 380.0 ]
