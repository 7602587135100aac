# DJI Zenmuse Z3 at 1280x720, the paper's intrinsics (section IV-B), no distortion.
# ROS camera_info format; `nestedtag calibrate` writes the same format for your camera.
# Put your own file anywhere and pass it with --camera PATH.
image_width: 1280
image_height: 720
camera_name: zenmuse_z3
camera_matrix:
  rows: 3
  cols: 3
  data: [1048.9125, 0.0, 662.2501, 0.0, 1045.4800, 370.6075, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0, 0.0, 0.0, 0.0, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [1048.9125, 0.0, 662.2501, 0.0, 0.0, 1045.4800, 370.6075, 0.0, 0.0, 0.0, 1.0, 0.0]
