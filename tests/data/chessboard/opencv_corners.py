"""OpenCV's chessboard corners for the 26 OpenCV sample views (left01..14, right01..14, no 10).

Reference data for `reefmap::calibrate::detect`'s test `opencv_sample_views_match_opencv`:
cv2.findChessboardCorners (pattern 9x6, flags 0) refined by cv2.cornerSubPix with the classic
calibration sample's settings (winSize (11, 11), zeroZone (-1, -1), criteria EPS + MAX_ITER,
30, 0.001). Pixel centres at integer coordinates (OpenCV's convention).

Run from the repository root, with a Python that has opencv-python-headless and numpy
(a venv outside the repository):

    python3 -m venv /tmp/venv_cv && /tmp/venv_cv/bin/pip install opencv-python-headless numpy
    /tmp/venv_cv/bin/python tests/data/chessboard/opencv_corners.py \
        "$REEFMAP_DATA/chessboard_opencv" tests/data/chessboard/opencv_corners.json
"""

import json
import sys
from pathlib import Path

import cv2

PATTERN = (9, 6)
VIEWS = [f"{side}{k:02d}.jpg" for side in ("left", "right") for k in range(1, 15) if k != 10]


def main() -> None:
    folder, out = Path(sys.argv[1]), Path(sys.argv[2])
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
    views = {}
    for name in VIEWS:
        gray = cv2.imread(str(folder / name), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise SystemExit(f"cannot read {folder / name}")
        found, corners = cv2.findChessboardCorners(gray, PATTERN, None)
        if not found:
            views[name] = None
            continue
        corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), criteria)
        views[name] = [[round(float(x), 4), round(float(y), 4)] for x, y in corners.reshape(-1, 2)]
    doc = {
        "generator": "tests/data/chessboard/opencv_corners.py",
        "opencv_version": cv2.__version__,
        "pattern": list(PATTERN),
        "corner_subpix": {"win_size": [11, 11], "zero_zone": [-1, -1], "max_iter": 30, "eps": 0.001},
        "order": "row-major as returned by findChessboardCorners: corner k is (col k % 9, row k / 9)",
        "views": views,
    }
    # One view per line: small diffs when regenerated.
    head = json.dumps({k: v for k, v in doc.items() if k != "views"}, indent=1)[:-2]
    lines = [f" {json.dumps(k)}: {json.dumps(v)}" for k, v in views.items()]
    out.write_text(head + ',\n "views": {\n' + ",\n".join(lines) + "\n }\n}\n")


if __name__ == "__main__":
    main()
