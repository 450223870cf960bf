#!/usr/bin/env python3
"""Write the small ROS 2 MCAP test bags in this folder, with tools other than reefmap.

Run from the repository root:

    /tmp/venv/bin/python tests/data/bags/make_bags.py

Needs (pip): mcap, mcap-ros2-support, rosbags, Pillow, numpy. Everything is fixed (no
clock, no randomness), so re-running gives byte-identical files with the same tool versions.
After writing, every bag is read back (mcap-ros2-support's decoder; rosbags for the
big-endian one) and checked against what `expected.json` says; any mismatch is an error.

See README.md for what each bag covers and the layout of `expected.json`.
"""

import hashlib
import io
import json
import math
import sys
from importlib.metadata import version
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer
from PIL import Image as PilImage
from rosbags.typesys import Stores, get_typestore

OUT_DIR = Path(__file__).resolve().parent
TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)

T0_NS = 1_700_000_000 * 1_000_000_000  # 2023-11-14T22:13:20Z, whole second
IMAGE_DT_NS = 50_000_000  # 20 Hz
IMU_DT_NS = 5_000_000  # 200 Hz
W, H = 32, 24

JPEG_TOLERANCE = 3

# --------------------------------------------------------------------------------------------
# schema texts: ros2msg, the definition then each nested type after a line of 80 '=' and
# "MSG: pkg/Type" (rosbags' generator, the same layout rosbag2 writes, without comments)
# --------------------------------------------------------------------------------------------

TYPES = [
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/msg/CameraInfo",
    "sensor_msgs/msg/Imu",
    "tf2_msgs/msg/TFMessage",
    "geometry_msgs/msg/PoseStamped",
    "std_msgs/msg/String",
]


def msgdef(typename):
    text, _md5 = TYPESTORE.generate_msgdef(typename, ros_version=2)
    return text


SCHEMAS = {t: msgdef(t) for t in TYPES}


# --------------------------------------------------------------------------------------------
# content
# --------------------------------------------------------------------------------------------


def stamp(ns):
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def header(ns, frame_id):
    return {"stamp": stamp(ns), "frame_id": frame_id}


def image_stamp(k):
    return T0_NS + k * IMAGE_DT_NS


def imu_stamp(i):
    return T0_NS + i * IMU_DT_NS


def mono8_pixels(k, cam):
    """Gray values, h x w, uint8."""
    y, x = np.mgrid[0:H, 0:W]
    return ((x * 8 + y * 5 + k * 17 + cam * 60) % 256).astype(np.uint8)


def rgb_pixels_raw(k, cam):
    """RGB, h x w x 3, uint8 (sharp patterns, for raw and PNG images)."""
    y, x = np.mgrid[0:H, 0:W]
    r = (x * 7 + k * 13 + cam * 31) % 256
    g = (y * 10 + k * 29 + cam * 7) % 256
    b = (x * 3 + y * 4 + k * 41 + 100 + (x ^ y) * 2) % 256
    return np.stack([r, g, b], axis=-1).astype(np.uint8)


def rgb_pixels_smooth(k):
    """RGB, h x w x 3, uint8 (smooth gradients, for the JPEG)."""
    y, x = np.mgrid[0:H, 0:W]
    r = 40 + x * 5 + k * 10
    g = 30 + y * 7 + k * 5
    b = 220 - x * 3 - y * 2
    return np.stack([r, g, b], axis=-1).astype(np.uint8)


def mono16_pixels(k):
    """16-bit values, h x w (both bytes vary, so a swapped byte order shows)."""
    y, x = np.mgrid[0:H, 0:W]
    return ((x * 2053 + y * 719 + k * 10007 + 0x0102) & 0xFFFF).astype(np.uint16)


def image_msg(ns, frame_id, encoding, step, data, is_bigendian=0):
    return {
        "header": header(ns, frame_id),
        "height": H,
        "width": W,
        "encoding": encoding,
        "is_bigendian": is_bigendian,
        "step": step,
        "data": bytes(data),
    }


def mono8_padded_bytes(px, step, pad=0xEE):
    rows = np.full((H, step), pad, dtype=np.uint8)
    rows[:, :W] = px
    return rows.tobytes()


D = [-0.1, 0.01, 0.001, -0.002, 0.0]
K = [30.0, 0.0, 15.5, 0.0, 31.0, 11.5, 0.0, 0.0, 1.0]
R = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
P = [30.0, 0.0, 15.5, 0.0, 0.0, 31.0, 11.5, 0.0, 0.0, 0.0, 1.0, 0.0]


def camera_info_msg(ns, frame_id):
    return {
        "header": header(ns, frame_id),
        "height": H,
        "width": W,
        "distortion_model": "plumb_bob",
        "d": list(D),
        "k": list(K),
        "r": list(R),
        "p": list(P),
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def camera_info_expected(frame_id, stamps):
    return {
        "type": "sensor_msgs/msg/CameraInfo",
        "frame_id": frame_id,
        "stamps_ns": stamps,
        "width": W,
        "height": H,
        "distortion_model": "plumb_bob",
        "d": D,
        "k": K,
        "r": R,
        "p": P,
    }


GYRO_COV = [2.0e-6, 0.0, 0.0, 0.0, 2.0e-6, 0.0, 0.0, 0.0, 2.0e-6]
ACCEL_COV = [8.0e-4, 0.0, 0.0, 0.0, 8.0e-4, 0.0, 0.0, 0.0, 8.0e-4]
ORIENT_COV = [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]


def imu_sample(i):
    return (0.01 * i, -0.02, 0.03), (0.1, 0.2, 9.81)


def imu_msg(i):
    gyro, accel = imu_sample(i)
    return {
        "header": header(imu_stamp(i), "imu0"),
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        "orientation_covariance": list(ORIENT_COV),
        "angular_velocity": dict(zip("xyz", gyro)),
        "angular_velocity_covariance": list(GYRO_COV),
        "linear_acceleration": dict(zip("xyz", accel)),
        "linear_acceleration_covariance": list(ACCEL_COV),
    }


def imu_expected(n):
    return {
        "type": "sensor_msgs/msg/Imu",
        "frame_id": "imu0",
        "stamps_ns": [imu_stamp(i) for i in range(n)],
        "gyro": [list(imu_sample(i)[0]) for i in range(n)],
        "accel": [list(imu_sample(i)[1]) for i in range(n)],
        "orientation_covariance": ORIENT_COV,
        "angular_velocity_covariance": GYRO_COV,
        "linear_acceleration_covariance": ACCEL_COV,
    }


S45 = math.sin(math.pi / 4)
C45 = math.cos(math.pi / 4)
TRANSFORMS = [
    # parent, child, translation, rotation (x, y, z, w)
    ("body", "imu0", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
    ("body", "cam0", [0.05, 0.0, -0.03], [0.0, 0.0, S45, C45]),
    ("body", "cam1", [0.15, 0.0, -0.03], [0.0, 0.0, S45, C45]),
]


def tf_static_msg(ns):
    return {
        "transforms": [
            {
                "header": header(ns, parent),
                "child_frame_id": child,
                "transform": {
                    "translation": dict(zip("xyz", t)),
                    "rotation": dict(zip("xyzw", q)),
                },
            }
            for parent, child, t, q in TRANSFORMS
        ]
    }


def tf_expected(ns):
    return {
        "type": "tf2_msgs/msg/TFMessage",
        "stamps_ns": [ns],
        "transforms": [
            {"stamp_ns": ns, "parent": p, "child": c, "translation": t, "rotation_xyzw": q}
            for p, c, t, q in TRANSFORMS
        ],
    }


def gt_position(k):
    return [0.1 * k, 0.0, 1.5]


def pose_msg(k):
    x, y, z = gt_position(k)
    return {
        "header": header(image_stamp(k), "world"),
        "pose": {
            "position": {"x": x, "y": y, "z": z},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
    }


def gt_expected(n):
    return {
        "type": "geometry_msgs/msg/PoseStamped",
        "frame_id": "world",
        "stamps_ns": [image_stamp(k) for k in range(n)],
        "positions": [gt_position(k) for k in range(n)],
        "orientations_xyzw": [[0.0, 0.0, 0.0, 1.0] for _ in range(n)],
    }


def encode_jpeg(rgb):
    buf = io.BytesIO()
    # 4:4:4 (no chroma subsampling), so decoders differ only by IDCT / colour rounding
    PilImage.fromarray(rgb, "RGB").save(buf, format="JPEG", quality=90, subsampling=0)
    return buf.getvalue()


def encode_png(rgb):
    buf = io.BytesIO()
    PilImage.fromarray(rgb, "RGB").save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def decode_with_pillow(data):
    img = PilImage.open(io.BytesIO(data))
    img.load()
    return np.asarray(img.convert("RGB"))


# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------


class Plan:
    """Messages to write (sorted by log time, then by the order they were added), and what a
    reader must find."""

    def __init__(self):
        self.messages = []  # (log_time, seq_added, topic, type, msg)
        self.expected_topics = {}
        self.images = {}
        self.camera_info = {}
        self.imu = {}
        self.tf_static = {}
        self.ground_truth = {}
        self.strings = {}

    def add(self, ns, topic, typename, msg):
        self.messages.append((ns, len(self.messages), topic, typename, msg))
        entry = self.expected_topics.setdefault(topic, {"type": typename, "count": 0})
        assert entry["type"] == typename
        entry["count"] += 1

    def sorted_messages(self):
        return sorted(self.messages, key=lambda m: (m[0], m[1]))

    def add_image_frame(self, topic, info, ns, pixels):
        entry = self.images.setdefault(topic, dict(info, frames=[]))
        entry["frames"].append({"stamp_ns": ns, "pixels": [int(v) for v in pixels.reshape(-1)]})


def channel_sequences(messages):
    counters = {}
    for ns, _, topic, typename, msg in messages:
        seq = counters.get(topic, 0)
        counters[topic] = seq + 1
        yield ns, topic, typename, msg, seq


def write_with_ros2_writer(path, plan, compression, chunk_size):
    with open(path, "wb") as f:
        writer = Ros2Writer(f, chunk_size=chunk_size, compression=compression)
        schemas = {}
        for ns, topic, typename, msg, seq in channel_sequences(plan.sorted_messages()):
            if typename not in schemas:
                schemas[typename] = writer.register_msgdef(typename, SCHEMAS[typename])
            writer.write_message(
                topic, schemas[typename], msg, log_time=ns, publish_time=ns, sequence=seq
            )
        writer.finish()


def library_id(extra):
    return f"mcap-python/{version('mcap')} {extra}"


def plan_raw_le():
    p = Plan()
    p.add(T0_NS, "/tf_static", "tf2_msgs/msg/TFMessage", tf_static_msg(T0_NS))
    for i in range(41):
        p.add(imu_stamp(i), "/imu0", "sensor_msgs/msg/Imu", imu_msg(i))
    step0 = W + 3
    for k in range(5):
        ns = image_stamp(k)
        gray = mono8_pixels(k, 0)
        p.add(ns, "/cam0/camera_info", "sensor_msgs/msg/CameraInfo", camera_info_msg(ns, "cam0"))
        p.add(ns, "/cam0/image_raw", "sensor_msgs/msg/Image",
              image_msg(ns, "cam0", "mono8", step0, mono8_padded_bytes(gray, step0)))
        p.add_image_frame("/cam0/image_raw", {
            "encoding": "mono8", "width": W, "height": H, "step": step0, "is_bigendian": 0,
            "frame_id": "cam0", "canonical": "gray8", "tolerance": 0,
        }, ns, gray)
        rgb = rgb_pixels_raw(k, 1)
        bgr = rgb[:, :, ::-1]
        p.add(ns, "/cam1/camera_info", "sensor_msgs/msg/CameraInfo", camera_info_msg(ns, "cam1"))
        p.add(ns, "/cam1/image_raw", "sensor_msgs/msg/Image",
              image_msg(ns, "cam1", "bgr8", 3 * W, np.ascontiguousarray(bgr).tobytes()))
        p.add_image_frame("/cam1/image_raw", {
            "encoding": "bgr8", "width": W, "height": H, "step": 3 * W, "is_bigendian": 0,
            "frame_id": "cam1", "canonical": "rgb8", "tolerance": 0,
        }, ns, rgb)
        p.add(ns, "/gt/pose", "geometry_msgs/msg/PoseStamped", pose_msg(k))
    stamps = [image_stamp(k) for k in range(5)]
    p.camera_info = {
        "/cam0/camera_info": camera_info_expected("cam0", stamps),
        "/cam1/camera_info": camera_info_expected("cam1", stamps),
    }
    p.imu = {"/imu0": imu_expected(41)}
    p.tf_static = {"/tf_static": tf_expected(T0_NS)}
    p.ground_truth = {"/gt/pose": gt_expected(5)}
    return p


def plan_compressed():
    p = Plan()
    for k in range(4):
        ns = image_stamp(k)
        p.add(ns, "/cam0/camera_info", "sensor_msgs/msg/CameraInfo", camera_info_msg(ns, "cam0"))
        jpeg = encode_jpeg(rgb_pixels_smooth(k))
        p.add(ns, "/cam0/image_raw/compressed", "sensor_msgs/msg/CompressedImage",
              {"header": header(ns, "cam0"), "format": "jpeg", "data": jpeg})
        p.add_image_frame("/cam0/image_raw/compressed", {
            "format": "jpeg", "width": W, "height": H, "frame_id": "cam0",
            "canonical": "rgb8", "tolerance": JPEG_TOLERANCE,
            "decoded_by": f"Pillow {version('Pillow')} (libjpeg-turbo)",
        }, ns, decode_with_pillow(jpeg))
        p.add(ns, "/cam1/camera_info", "sensor_msgs/msg/CameraInfo", camera_info_msg(ns, "cam1"))
        rgb = rgb_pixels_raw(k, 1)
        png = encode_png(rgb)
        assert np.array_equal(decode_with_pillow(png), rgb)
        p.add(ns, "/cam1/image_raw/compressed", "sensor_msgs/msg/CompressedImage",
              {"header": header(ns, "cam1"), "format": "png", "data": png})
        p.add_image_frame("/cam1/image_raw/compressed", {
            "format": "png", "width": W, "height": H, "frame_id": "cam1",
            "canonical": "rgb8", "tolerance": 0,
        }, ns, rgb)
    stamps = [image_stamp(k) for k in range(4)]
    p.camera_info = {
        "/cam0/camera_info": camera_info_expected("cam0", stamps),
        "/cam1/camera_info": camera_info_expected("cam1", stamps),
    }
    return p


def plan_big_endian():
    p = Plan()
    for i in range(21):
        p.add(imu_stamp(i), "/imu0", "sensor_msgs/msg/Imu", imu_msg(i))
    for k in range(3):
        ns = image_stamp(k)
        px = mono16_pixels(k)
        p.add(ns, "/cam0/image_raw", "sensor_msgs/msg/Image",
              image_msg(ns, "cam0", "mono16", 2 * W, px.astype(">u2").tobytes(), is_bigendian=1))
        p.add_image_frame("/cam0/image_raw", {
            "encoding": "mono16", "width": W, "height": H, "step": 2 * W, "is_bigendian": 1,
            "frame_id": "cam0", "canonical": "gray16", "tolerance": 0,
        }, ns, px)
    p.imu = {"/imu0": imu_expected(21)}
    return p


def plan_no_summary():
    p = Plan()
    for k in range(3):
        ns = image_stamp(k)
        gray = mono8_pixels(k, 2)
        p.add(ns, "/cam0/image_raw", "sensor_msgs/msg/Image",
              image_msg(ns, "cam0", "mono8", W, gray.tobytes()))
        p.add_image_frame("/cam0/image_raw", {
            "encoding": "mono8", "width": W, "height": H, "step": W, "is_bigendian": 0,
            "frame_id": "cam0", "canonical": "gray8", "tolerance": 0,
        }, ns, gray)
    return p


def plan_no_images():
    p = Plan()
    data = []
    for k in range(10):
        text = f"hello reefmap {k}"
        p.add(T0_NS + k * 100_000_000, "/chatter", "std_msgs/msg/String", {"data": text})
        data.append(text)
    p.strings = {"/chatter": {
        "type": "std_msgs/msg/String",
        "stamps_ns": [T0_NS + k * 100_000_000 for k in range(10)],
        "data": data,
    }}
    return p


# ---- the rosbags, big-endian, unchunked bag ----


def to_rosbags(typename, value):
    """A message dict (as written above) -> a rosbags message object."""
    cls = TYPESTORE.types[typename]
    fields = TYPESTORE.fielddefs[typename][1]
    kwargs = {}
    for name, desc in fields:
        v = value[name]
        kind, rest = desc
        if kind == 2:  # nested message
            kwargs[name] = to_rosbags(rest, v)
        elif kind in (3, 4):  # array / sequence
            elem = rest[0]
            if elem[0] == 2:
                kwargs[name] = [to_rosbags(elem[1], e) for e in v]
            elif elem[1][0] in ("uint8", "octet", "byte"):
                kwargs[name] = np.frombuffer(bytes(v), dtype=np.uint8)
            elif elem[1][0] == "float64":
                kwargs[name] = np.array(v, dtype=np.float64)
            else:
                raise ValueError(f"unhandled array {typename}.{name}: {desc}")
        else:
            kwargs[name] = v
    return cls(**kwargs)


def write_big_endian(path, plan):
    with open(path, "wb") as f:
        w = McapWriter(f, use_chunking=False, compression=CompressionType.NONE)
        w.start(profile="ros2", library=library_id(f"rosbags/{version('rosbags')}"))
        schema_ids, channel_ids = {}, {}
        for ns, topic, typename, msg, seq in channel_sequences(plan.sorted_messages()):
            if typename not in schema_ids:
                schema_ids[typename] = w.register_schema(
                    typename, "ros2msg", SCHEMAS[typename].encode())
            if topic not in channel_ids:
                channel_ids[topic] = w.register_channel(topic, "cdr", schema_ids[typename])
            data = bytes(TYPESTORE.serialize_cdr(
                to_rosbags(typename, msg), typename, little_endian=False))
            assert data[:4] == b"\x00\x00\x00\x00", data[:4]
            w.add_message(channel_ids[topic], log_time=ns, data=data, publish_time=ns,
                          sequence=seq)
        w.finish()


def write_no_summary(path, plan):
    with open(path, "wb") as f:
        w = McapWriter(
            f,
            compression=CompressionType.ZSTD,
            index_types=IndexType.NONE,
            repeat_channels=False,
            repeat_schemas=False,
            use_statistics=False,
            use_summary_offsets=False,
        )
        w.start(profile="ros2", library=library_id(f"mcap-ros2-support/{version('mcap-ros2-support')}"))
        schema_ids, channel_ids, encoders = {}, {}, {}
        for ns, topic, typename, msg, seq in channel_sequences(plan.sorted_messages()):
            if typename not in schema_ids:
                schema_ids[typename] = w.register_schema(
                    typename, "ros2msg", SCHEMAS[typename].encode())
                encoders[typename] = serialize_dynamic(typename, SCHEMAS[typename])[typename]
            if topic not in channel_ids:
                channel_ids[topic] = w.register_channel(topic, "cdr", schema_ids[typename])
            w.add_message(channel_ids[topic], log_time=ns, data=encoders[typename](msg),
                          publish_time=ns, sequence=seq)
        w.finish()


# --------------------------------------------------------------------------------------------
# checking: read every bag back with other code than wrote it
# --------------------------------------------------------------------------------------------


def fail(msg):
    raise SystemExit(f"CHECK FAILED: {msg}")


def check_eq(what, got, want):
    if got != want:
        fail(f"{what}: got {got!r}, want {want!r}")


def stamp_ns(h):
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def decoded_pixels(topic_type, m, info):
    if topic_type == "sensor_msgs/msg/CompressedImage":
        return decode_with_pillow(bytes(m.data)).reshape(-1)
    data = bytes(m.data)
    rows = np.frombuffer(data, dtype=np.uint8).reshape(m.height, m.step)
    if m.encoding == "mono8":
        return rows[:, : m.width].reshape(-1)
    if m.encoding == "bgr8":
        return rows[:, : 3 * m.width].reshape(m.height, m.width, 3)[:, :, ::-1].reshape(-1)
    if m.encoding == "rgb8":
        return rows[:, : 3 * m.width].reshape(-1)
    if m.encoding == "mono16":
        dt = ">u2" if m.is_bigendian else "<u2"
        return np.frombuffer(rows[:, : 2 * m.width].tobytes(), dtype=dt).reshape(-1)
    fail(f"unhandled encoding {m.encoding}")


def check_messages(name, exp, messages):
    """messages: (topic, schema name, log_time, decoded) in file order."""
    counts = {}
    by_topic = {}
    for topic, schema, log_time, m in messages:
        counts.setdefault(topic, {"type": schema, "count": 0})["count"] += 1
        by_topic.setdefault(topic, []).append((log_time, m))
    check_eq(f"{name} topics", counts, exp["topics"])
    for topic, e in exp["images"].items():
        msgs = by_topic[topic]
        check_eq(f"{name} {topic} count", len(msgs), len(e["frames"]))
        for (log_time, m), frame in zip(msgs, e["frames"]):
            check_eq(f"{name} {topic} stamp", stamp_ns(m.header), frame["stamp_ns"])
            check_eq(f"{name} {topic} log time", log_time, frame["stamp_ns"])
            check_eq(f"{name} {topic} frame_id", m.header.frame_id, e["frame_id"])
            if "encoding" in e:
                for field in ("encoding", "width", "height", "step", "is_bigendian"):
                    check_eq(f"{name} {topic} {field}", getattr(m, field), e[field])
            else:
                check_eq(f"{name} {topic} format", m.format, e["format"])
            px = [int(v) for v in decoded_pixels(counts[topic]["type"], m, e)]
            check_eq(f"{name} {topic} pixels", px, frame["pixels"])
    for topic, e in exp["camera_info"].items():
        msgs = by_topic[topic]
        check_eq(f"{name} {topic} stamps", [stamp_ns(m.header) for _, m in msgs], e["stamps_ns"])
        for _, m in msgs:
            check_eq(f"{name} {topic} frame", m.header.frame_id, e["frame_id"])
            check_eq(f"{name} {topic} size", (m.width, m.height), (e["width"], e["height"]))
            check_eq(f"{name} {topic} model", m.distortion_model, e["distortion_model"])
            for f in ("d", "k", "r", "p"):
                check_eq(f"{name} {topic} {f}", [float(v) for v in getattr(m, f)], e[f])
    for topic, e in exp["imu"].items():
        msgs = by_topic[topic]
        check_eq(f"{name} {topic} stamps", [stamp_ns(m.header) for _, m in msgs], e["stamps_ns"])
        v3 = lambda v: [float(v.x), float(v.y), float(v.z)]  # noqa: E731
        check_eq(f"{name} {topic} gyro", [v3(m.angular_velocity) for _, m in msgs], e["gyro"])
        check_eq(f"{name} {topic} accel", [v3(m.linear_acceleration) for _, m in msgs], e["accel"])
        for _, m in msgs:
            check_eq(f"{name} {topic} frame", m.header.frame_id, e["frame_id"])
            for f in ("orientation_covariance", "angular_velocity_covariance",
                      "linear_acceleration_covariance"):
                check_eq(f"{name} {topic} {f}", [float(v) for v in getattr(m, f)], e[f])
    for topic, e in exp["tf_static"].items():
        msgs = by_topic[topic]
        got = []
        for _, m in msgs:
            for t in m.transforms:
                tr, q = t.transform.translation, t.transform.rotation
                got.append({"stamp_ns": stamp_ns(t.header), "parent": t.header.frame_id,
                            "child": t.child_frame_id, "translation": [tr.x, tr.y, tr.z],
                            "rotation_xyzw": [q.x, q.y, q.z, q.w]})
        check_eq(f"{name} {topic} transforms", got, e["transforms"])
    for topic, e in exp["ground_truth"].items():
        msgs = by_topic[topic]
        check_eq(f"{name} {topic} stamps", [stamp_ns(m.header) for _, m in msgs], e["stamps_ns"])
        pos = [[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in msgs]
        check_eq(f"{name} {topic} positions", pos, e["positions"])
        q = [[m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
              m.pose.orientation.w] for _, m in msgs]
        check_eq(f"{name} {topic} orientations", q, e["orientations_xyzw"])
    for topic, e in exp["strings"].items():
        msgs = by_topic[topic]
        check_eq(f"{name} {topic} stamps", [t for t, _ in msgs], e["stamps_ns"])
        check_eq(f"{name} {topic} data", [m.data for _, m in msgs], e["data"])


def check_bag(name, exp):
    path = OUT_DIR / name
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        check_eq(f"{name} profile", header.profile, "ros2")
        summary = reader.get_summary()
        check_eq(f"{name} has summary", summary is not None, exp["has_summary"])
        if summary is not None:
            chunks = summary.chunk_indexes
            check_eq(f"{name} chunk count", len(chunks), exp["chunks"])
            for c in chunks:
                check_eq(f"{name} chunk compression", c.compression, exp["compression"])
            check_eq(f"{name} message count", summary.statistics.message_count,
                     exp["message_count"])
            for s in summary.schemas.values():
                check_eq(f"{name} schema encoding", s.encoding, "ros2msg")
                check_eq(f"{name} schema text {s.name}", s.data.decode(), SCHEMAS[s.name])
    messages = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            check_eq(f"{name} message encoding", channel.message_encoding, "cdr")
            check_eq(f"{name} cdr byte order",
                     message.data[:4],
                     b"\x00\x00\x00\x00" if exp["cdr_byte_order"] == "big" else b"\x00\x01\x00\x00")
            messages.append((channel.topic, schema.name, message.log_time, decoded))
    check_eq(f"{name} total", len(messages), exp["message_count"])
    check_messages(name, exp, messages)
    if exp["cdr_byte_order"] == "big":
        # and by rosbags, which wrote it
        messages = []
        with open(path, "rb") as f:
            reader = make_reader(f)
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                m = TYPESTORE.deserialize_cdr(message.data, schema.name)
                messages.append((channel.topic, schema.name, message.log_time, m))
        check_messages(name + " (rosbags)", exp, messages)


def check_raw_layout(name, exp):
    """The unchunked bag holds no Chunk record; the summary-less one has footer offsets 0."""
    data = (OUT_DIR / name).read_bytes()
    footer = data[-8 - 29: -8]
    check_eq(f"{name} footer opcode", footer[0], 0x02)
    summary_start = int.from_bytes(footer[9:17], "little")
    summary_offset_start = int.from_bytes(footer[17:25], "little")
    if not exp["has_summary"]:
        check_eq(f"{name} footer summary_start", summary_start, 0)
        check_eq(f"{name} footer summary_offset_start", summary_offset_start, 0)
    # walk the records after the magic
    pos, opcodes = 8, set()
    while pos < len(data) - 8:
        op = data[pos]
        length = int.from_bytes(data[pos + 1: pos + 9], "little")
        opcodes.add(op)
        pos += 9 + length
    check_eq(f"{name} record walk ends at magic", pos, len(data) - 8)
    check_eq(f"{name} has chunk records", 0x06 in opcodes, exp["chunked"])


# --------------------------------------------------------------------------------------------
# expected.json, compact: one line per array of scalars
# --------------------------------------------------------------------------------------------


def to_compact_json(value, indent=0):
    pad = " " * indent
    if isinstance(value, dict):
        if not value:
            return "{}"
        if all(not isinstance(v, (dict, list)) for v in value.values()) and len(value) <= 4:
            # a small record (a topic's type and count): one line
            return json.dumps(value, separators=(", ", ": "))
        items = [f'{pad} {json.dumps(k)}: {to_compact_json(v, indent + 1)}' for k, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(value, list):
        if all(not isinstance(v, (dict, list)) for v in value):
            return json.dumps(value, separators=(",", ":"))
        if all(isinstance(v, list) and all(not isinstance(x, (dict, list)) for x in v) for v in value):
            # a list of short rows (IMU samples): one line
            return json.dumps(value, separators=(",", ":"))
        items = [f"{pad} {to_compact_json(v, indent + 1)}" for v in value]
        return "[\n" + ",\n".join(items) + "\n" + pad + "]"
    return json.dumps(value)


def main():
    bags = {}

    def record(name, plan, **layout):
        bags[name] = dict(
            layout,
            message_count=len(plan.messages),
            topics=dict(sorted(plan.expected_topics.items())),
            images=plan.images,
            camera_info=plan.camera_info,
            imu=plan.imu,
            tf_static=plan.tf_static,
            ground_truth=plan.ground_truth,
            strings=plan.strings,
        )

    p = plan_raw_le()
    write_with_ros2_writer(OUT_DIR / "py_raw_le.mcap", p, CompressionType.ZSTD, 16 * 1024)
    record("py_raw_le.mcap", p, writer="mcap_ros2.writer.Writer", chunked=True, chunks=3,
           compression="zstd", has_summary=True, cdr_byte_order="little")

    p = plan_compressed()
    write_with_ros2_writer(OUT_DIR / "py_compressed.mcap", p, CompressionType.LZ4, 8 * 1024)
    record("py_compressed.mcap", p, writer="mcap_ros2.writer.Writer", chunked=True, chunks=2,
           compression="lz4", has_summary=True, cdr_byte_order="little")

    p = plan_big_endian()
    write_big_endian(OUT_DIR / "py_big_endian_unchunked.mcap", p)
    record("py_big_endian_unchunked.mcap", p,
           writer="mcap.writer.Writer + rosbags serialize_cdr(little_endian=False)",
           chunked=False, chunks=0, compression="", has_summary=True, cdr_byte_order="big")

    p = plan_no_summary()
    write_no_summary(OUT_DIR / "py_no_summary.mcap", p)
    record("py_no_summary.mcap", p,
           writer="mcap.writer.Writer (index_types=NONE, no repeats/statistics/offsets)",
           chunked=True, chunks=None, compression="zstd", has_summary=False,
           cdr_byte_order="little")

    p = plan_no_images()
    write_with_ros2_writer(OUT_DIR / "py_no_images.mcap", p, CompressionType.ZSTD, 1024 * 1024)
    record("py_no_images.mcap", p, writer="mcap_ros2.writer.Writer", chunked=True, chunks=1,
           compression="zstd", has_summary=True, cdr_byte_order="little")

    for name, exp in bags.items():
        check_bag(name, exp)
        check_raw_layout(name, exp)

    doc = {
        "generated_by": "tests/data/bags/make_bags.py",
        "tools": {t: version(t) for t in
                  ("mcap", "mcap-ros2-support", "rosbags", "Pillow", "numpy")},
        "t0_ns": T0_NS,
        "notes": [
            "pixels: row-major, without row padding; canonical gray8 / gray16: one value per "
            "pixel; rgb8: R,G,B per pixel, flattened (bgr8 sources are given as RGB)",
            "tolerance: the largest per-value difference a reader's decode may show (JPEG: "
            "values are Pillow/libjpeg-turbo's decode; other decoders round differently)",
            "stamps are header stamps in ns since the epoch; each message's log and publish "
            "time equal its header stamp (tf_static: the transforms' stamp)",
            "chunks: Chunk records in the file (null: not recorded, the file has no summary)",
        ],
        "bags": bags,
    }
    text = to_compact_json(doc) + "\n"
    (OUT_DIR / "expected.json").write_text(text)

    for name in [*bags, "expected.json"]:
        data = (OUT_DIR / name).read_bytes()
        print(f"{hashlib.sha256(data).hexdigest()}  {len(data):7d}  {name}")
    print("all bags read back and match expected.json", file=sys.stderr)


if __name__ == "__main__":
    main()
