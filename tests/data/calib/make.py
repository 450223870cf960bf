"""Write euroc-camchain-imucam.yaml: EuRoC's cam0 / cam1 (their sensor.yaml files, copied here
from the dataset's mav0/camN/) as Kalibr writes a camchain-imucam.

Run from the repository root: python -m venv /tmp/venv && /tmp/venv/bin/pip install numpy pyyaml
&& /tmp/venv/bin/python tests/data/calib/make.py

Kalibr's T_cam_imu maps IMU coordinates into the camera's: the inverse of EuRoC's T_BS (the body
is the IMU). T_cn_cnm1 maps camera n-1's coordinates into camera n's: T_c1_imu T_c0_imu^-1.
"""

import numpy as np
import yaml

DIR = "tests/data/calib/"


def sensor(name):
    with open(DIR + f"euroc_{name}_sensor.yaml") as f:
        return yaml.safe_load(f.read().replace("%YAML:1.0", ""))


def rows(m):
    return [[float(repr_float) for repr_float in r] for r in m.tolist()]


out = {}
previous = None
for n in range(2):
    s = sensor(f"cam{n}")
    t_bs = np.array(s["T_BS"]["data"], dtype=float).reshape(4, 4)
    t_cam_imu = np.linalg.inv(t_bs)
    cam = {
        "camera_model": "pinhole",
        "intrinsics": [float(v) for v in s["intrinsics"]],
        "distortion_model": "radtan",
        "distortion_coeffs": [float(v) for v in s["distortion_coefficients"]],
        "resolution": [int(v) for v in s["resolution"]],
        "rostopic": f"/cam{n}/image_raw",
        "T_cam_imu": rows(t_cam_imu),
        "timeshift_cam_imu": 0.0,
    }
    if previous is not None:
        cam["T_cn_cnm1"] = rows(t_cam_imu @ np.linalg.inv(previous))
        cam["cam_overlaps"] = [0]
    else:
        cam["cam_overlaps"] = [1]
    previous = t_cam_imu
    out[f"cam{n}"] = cam

with open(DIR + "euroc-camchain-imucam.yaml", "w") as f:
    yaml.safe_dump(out, f, default_flow_style=None, sort_keys=False)
