image_width: 1280
image_height: 720
camera_name: wide
camera_matrix:
  rows: 3
  cols: 3
  data: [640.5, 0, 639.2, 0, 641.1, 362.4, 0, 0, 1]
distortion_model: rational_polynomial
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.291, 0.0832, 0.00041, -0.00022, -0.0101]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [640.5, 0, 639.2, 0, 0, 641.1, 362.4, 0, 0, 0, 1, 0]
