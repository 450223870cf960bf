"""OpenCV's chessboard corners of the left/right sample images, for the Zhang calibration tests.

Detects the 9x6 inner corners of OpenCV's stereo sample images (left01..14.jpg and
right01..14.jpg, no 10; 640x480, 25 mm squares) with cv2.findChessboardCorners and refines
them with cv2.cornerSubPix (winSize (11, 11), zeroZone (-1, -1), criteria EPS | MAX_ITER,
30 iterations, 0.001), as OpenCV's calibration sample does, and writes
opencv_corners_zhang.json beside this script. The Rust tests in src/calibrate/zhang.rs and
src/calibrate/rig.rs read only that JSON, so they run without OpenCV or the images.

Corners are listed in OpenCV's order: row-major over the pattern, 9 per row, so corner k
is board point (k % 9, k // 9) * square_m on the board's z = 0 plane. An image whose board
was not found has null corners.

Run (from the repository root; the venv lives outside the repository):

    python3 -m venv /tmp/venv_cv2
    /tmp/venv_cv2/bin/pip install opencv-python-headless numpy
    /tmp/venv_cv2/bin/python tests/data/chessboard/opencv_corners_zhang.py \
        /work/shared/data/chessboard_opencv
"""

import json
import os
import sys

import cv2

PATTERN = (9, 6)
SQUARE_M = 0.025
INDICES = [1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14]
CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)


def detect(path):
    """The refined corners of one image as [[u, v], ...], or None; and the image size."""
    gray = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if gray is None:
        raise SystemExit(f"cannot read {path}")
    found, corners = cv2.findChessboardCorners(gray, PATTERN)
    size = [gray.shape[1], gray.shape[0]]
    if not found:
        return None, size
    corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), CRITERIA)
    return [[float(u), float(v)] for u, v in corners.reshape(-1, 2)], size


def main():
    data = sys.argv[1] if len(sys.argv) > 1 else "/work/shared/data/chessboard_opencv"
    views = {}
    sizes = set()
    for side in ("left", "right"):
        for i in INDICES:
            name = f"{side}{i:02d}"
            corners, size = detect(os.path.join(data, f"{name}.jpg"))
            sizes.add(tuple(size))
            views[name] = corners
            print(name, "found" if corners else "NOT FOUND")
    if len(sizes) != 1:
        raise SystemExit(f"images differ in size: {sizes}")
    out = {
        "opencv_version": cv2.__version__,
        "pattern": list(PATTERN),
        "square_m": SQUARE_M,
        "image_size": list(sizes.pop()),
        "subpix": {"win_size": [11, 11], "zero_zone": [-1, -1], "max_iter": 30, "eps": 0.001},
        "views": views,
    }
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "opencv_corners_zhang.json")
    # One view per line: readable diffs, a third of the size of an indented dump.
    views = out.pop("views")
    head = json.dumps(out, indent=1)[:-2]
    body = ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in views.items())
    with open(path, "w") as f:
        f.write(f'{head},\n "views": {{\n{body}\n }}\n}}\n')
    print("wrote", path)


if __name__ == "__main__":
    main()
