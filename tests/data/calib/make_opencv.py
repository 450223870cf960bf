"""Write EuRoC's cam0 / cam1 (the sensor.yaml files beside this script) as OpenCV's FileStorage
writes calibrations: euroc-opencv-stereo.yml (M1 D1 M2 D2 R T, as cv::stereoCalibrate's results
are stored, with image_width / image_height) and euroc-opencv-cam0.yml (camera_matrix,
distortion_coefficients, as OpenCV's calibration sample writes one camera).

Run from the repository root: python -m venv /tmp/venv && /tmp/venv/bin/pip install numpy pyyaml
opencv-python-headless && /tmp/venv/bin/python tests/data/calib/make_opencv.py

R, T map cam0's coordinates into cam1's: T_c1_c0 = T_BS1^-1 T_BS0.
"""

import cv2
import numpy as np
import yaml

DIR = "tests/data/calib/"


def sensor(n):
    with open(DIR + f"euroc_cam{n}_sensor.yaml") as f:
        s = yaml.safe_load(f.read().replace("%YAML:1.0", ""))
    fu, fv, cu, cv = s["intrinsics"]
    k = np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1]], dtype=float)
    d = np.array(s["distortion_coefficients"] + [0.0], dtype=float).reshape(1, 5)
    t_bs = np.array(s["T_BS"]["data"], dtype=float).reshape(4, 4)
    return k, d, t_bs, s["resolution"]


k0, d0, t0, (w, h) = sensor(0)
k1, d1, t1, _ = sensor(1)
t_c1_c0 = np.linalg.inv(t1) @ t0

fs = cv2.FileStorage(DIR + "euroc-opencv-stereo.yml", cv2.FILE_STORAGE_WRITE)
fs.write("image_width", int(w))
fs.write("image_height", int(h))
fs.write("M1", k0)
fs.write("D1", d0)
fs.write("M2", k1)
fs.write("D2", d1)
fs.write("R", t_c1_c0[:3, :3].copy())
fs.write("T", t_c1_c0[:3, 3:].copy())
fs.release()

fs = cv2.FileStorage(DIR + "euroc-opencv-cam0.yml", cv2.FILE_STORAGE_WRITE)
fs.write("image_width", int(w))
fs.write("image_height", int(h))
fs.write("camera_matrix", k0)
fs.write("distortion_coefficients", d0.reshape(5, 1))
fs.release()
