"""Camera calibration: boards (``board``) and OpenCV calibration from views (``calibrate``).

Installed as ``nestedtag.calib``.
"""
