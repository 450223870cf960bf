"""Write EuRoC's cam0 (euroc_cam0_sensor.yaml beside this script) as a ROS
sensor_msgs/CameraInfo YAML, in the layout ROS's camera_calibration_parsers write
(writeCalibrationYml: image_width, image_height, camera_name, camera_matrix,
distortion_model, distortion_coefficients, rectification_matrix, projection_matrix; matrices
as rows / cols / data with flow-style data), as `camera_calibration` saves a monocular
calibration: euroc-ros-cam0.yaml. ROS itself is not installed here, so the layout is
reproduced from the parser's writer.

Run from the repository root: python -m venv /tmp/venv && /tmp/venv/bin/pip install pyyaml &&
/tmp/venv/bin/python tests/data/calib/make_ros.py
"""

import yaml

DIR = "tests/data/calib/"

with open(DIR + "euroc_cam0_sensor.yaml") as f:
    s = yaml.safe_load(f.read().replace("%YAML:1.0", ""))
fu, fv, cu, cv = s["intrinsics"]
w, h = s["resolution"]
d = s["distortion_coefficients"] + [0.0]


def matrix(name, rows, cols, data):
    return f"{name}:\n  rows: {rows}\n  cols: {cols}\n  data: [{', '.join(repr(float(x)) for x in data)}]\n"


text = (
    f"image_width: {w}\nimage_height: {h}\ncamera_name: cam0\n"
    + matrix("camera_matrix", 3, 3, [fu, 0, cu, 0, fv, cv, 0, 0, 1])
    + "distortion_model: plumb_bob\n"
    + matrix("distortion_coefficients", 1, 5, d)
    + matrix("rectification_matrix", 3, 3, [1, 0, 0, 0, 1, 0, 0, 0, 1])
    + matrix("projection_matrix", 3, 4, [fu, 0, cu, 0, 0, fv, cv, 0, 0, 0, 1, 0])
)
with open(DIR + "euroc-ros-cam0.yaml", "w") as f:
    f.write(text)
