image_width: 640
image_height: 480
camera_name: narrow_stereo/left
camera_matrix:
  rows: 3
  cols: 3
  data: [430.15433, 0, 311.71938, 0, 430.60474, 221.06581, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.363528, 0.099978, -0.001456, -0.000959, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [0.99962, 0.01873, -0.01994, -0.01848, 0.99977, 0.01263, 0.02017, -0.01226, 0.99972]
projection_matrix:
  rows: 3
  cols: 4
  data: [365.31232, 0, 319.46581, 0, 0, 365.31232, 235.07862, 0, 0, 0, 1, 0]
