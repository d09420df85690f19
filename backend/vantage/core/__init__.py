"""The numeric core: pure functions on numpy arrays (numpy, scipy, OpenCV only).

Conventions (README "Conventions"): lengths in mm, angles in radians, OpenCV camera frame (x right,
y down, z forward), OpenCV pixel origin (centre of the top-left pixel is (0, 0)), board pose
``X_cam = R(rvec)·X_board + tvec``.
"""
