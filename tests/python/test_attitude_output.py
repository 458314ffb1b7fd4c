"""Tests of `gyrocal attitude`'s outputs: the MCAP file (read with the `mcap` package and its
ROS 2 decoder, as a viewer would) and the CSV table, against each other and against the truth
of a simulated recording.

The binary is taken from the environment variable GYROCAL_BIN (scripts/test.sh builds it and
sets it):  GYROCAL_BIN=target/debug/gyrocal python -m pytest tests/python/test_attitude_output.py
"""

import csv
import json
import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory
from google.protobuf import descriptor_pb2, unknown_fields

TRANSFORM = "/gyrocal/model/transform"
POSE = "/gyrocal/model/pose"
POSE_COVARIANCE = "/gyrocal/model/pose_covariance"
ATTITUDE = "/gyrocal/attitude"
SPOTS = "/gyrocal/spots"
SKIPPED = "/gyrocal/skipped"
SCENE = "/gyrocal/scene"
SPOT_POINTS = "/gyrocal/spots/points"
RIG_TRANSFORMS = "/gyrocal/rig/transforms"
RIG_SCENE = "/gyrocal/rig/scene"
SCREENS = "/gyrocal/rig/screens"
CAMERAS = ["cam1", "cam2", "cam3", "cam4"]

# topic -> (schema name, schema encoding, message encoding)
CHANNELS = {
    TRANSFORM: ("foxglove.FrameTransform", "protobuf", "protobuf"),
    POSE: ("foxglove.PoseInFrame", "protobuf", "protobuf"),
    POSE_COVARIANCE: ("geometry_msgs/msg/PoseWithCovarianceStamped", "ros2msg", "cdr"),
    ATTITUDE: ("gyrocal.Attitude", "protobuf", "protobuf"),
    SPOTS: ("gyrocal.Spots", "protobuf", "protobuf"),
    SKIPPED: ("gyrocal.SkippedFrame", "protobuf", "protobuf"),
    SCENE: ("foxglove.SceneUpdate", "protobuf", "protobuf"),
    SPOT_POINTS: ("foxglove.PointCloud", "protobuf", "protobuf"),
    RIG_TRANSFORMS: ("foxglove.FrameTransforms", "protobuf", "protobuf"),
    RIG_SCENE: ("foxglove.SceneUpdate", "protobuf", "protobuf"),
    SCREENS: ("foxglove.PointCloud", "protobuf", "protobuf"),
    **{f"/gyrocal/{c}/calibration": ("foxglove.CameraCalibration", "protobuf", "protobuf")
       for c in CAMERAS},
    **{f"/gyrocal/{c}/annotations": ("foxglove.ImageAnnotations", "protobuf", "protobuf")
       for c in CAMERAS},
}
RIG_TOPICS = [RIG_TRANSFORMS, RIG_SCENE, SCREENS, *(f"/gyrocal/{c}/calibration" for c in CAMERAS)]
POSED_TOPICS = [TRANSFORM, POSE, POSE_COVARIANCE, ATTITUDE, SPOTS, SCENE, SPOT_POINTS]
SPOT_NAMES = ["A1", "A2", "B1", "B2"]

SIM_ARGS = ["--bin", "2", "--duration-s", "0.2", "--rate-hz", "50", "--frames-per-marker", "0"]
# The frame of the recording that loses one camera's image (so that it is skipped).
GAP_FRAME = 2
SIGMAS = 6.0
TIMEOUT_S = 120


def gyrocal_bin():
    path = os.environ.get("GYROCAL_BIN")
    if not path:
        pytest.fail(
            "GYROCAL_BIN is not set: run the tests through scripts/test.sh, or build the CLI "
            "(cargo build --locked -p gyrocal-cli) and set GYROCAL_BIN to target/debug/gyrocal"
        )
    if not Path(path).is_file():
        pytest.fail(f"GYROCAL_BIN={path} is not a file: build the CLI or fix the path")
    return path


def run_gyrocal(args, cwd, check=True):
    result = subprocess.run(
        [gyrocal_bin(), *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    if check and result.returncode != 0:
        pytest.fail(
            f"gyrocal {' '.join(map(str, args))} exited with {result.returncode}\n"
            f"stdout:\n{result.stdout}\nstderr:\n{result.stderr}"
        )
    return result


def stamp_ns(t):
    """A protobuf `google.protobuf.Timestamp` in ns."""
    return t.seconds * 1_000_000_000 + t.nanos


def ros_stamp_ns(t):
    return t.sec * 1_000_000_000 + t.nanosec


def drop_one_image(source, target, frame):
    """Copies the recording, leaving out one camera's image of the `frame`-th image stamp."""
    with open(source, "rb") as f, open(target, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        image_topics = sorted(
            c.topic
            for c in summary.channels.values()
            if summary.schemas[c.schema_id].name == "sensor_msgs/msg/Image"
        )
        assert len(image_topics) == 4, image_topics
        stamps = sorted(
            {m.log_time for _, c, m in reader.iter_messages(topics=image_topics)}
        )
        dropped = (image_topics[-1], stamps[frame])
        writer = Writer(out)
        writer.start()
        schema_ids = {
            sid: writer.register_schema(s.name, s.encoding, s.data)
            for sid, s in summary.schemas.items()
        }
        channel_ids = {
            cid: writer.register_channel(
                c.topic, c.message_encoding, schema_ids[c.schema_id], c.metadata
            )
            for cid, c in summary.channels.items()
        }
        left_out = 0
        for _, channel, message in reader.iter_messages(log_time_order=True):
            if (channel.topic, message.log_time) == dropped:
                left_out += 1
                continue
            writer.add_message(
                channel_ids[channel.id],
                message.log_time,
                message.data,
                message.publish_time,
                message.sequence,
            )
        writer.finish()
    assert left_out == 1
    return dropped


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """A short simulated recording with its rig (true cameras) and truth."""
    d = tmp_path_factory.mktemp("sim")
    run_gyrocal(["simulate", "-o", d / "sim.mcap", *SIM_ARGS], cwd=d)
    for name in ["sim.mcap", "sim.rig.toml", "sim.truth.json"]:
        assert (d / name).is_file(), f"simulate did not write {name}"
    truth = json.loads((d / "sim.truth.json").read_text())
    assert len(truth["frames"]) == 10
    return {"dir": d, "rig": d / "sim.rig.toml", "recording": d / "sim.mcap", "truth": truth}


@pytest.fixture(scope="module")
def out(sim, tmp_path_factory):
    """`attitude` of the simulated recording with one image left out (one frame skipped)."""
    d = tmp_path_factory.mktemp("attitude")
    gap = d / "gap.mcap"
    dropped = drop_one_image(sim["recording"], gap, GAP_FRAME)
    mcap_path, csv_path = d / "att.mcap", d / "table.csv"
    result = run_gyrocal(
        ["attitude", sim["rig"], gap, "-o", mcap_path, "--csv", csv_path, "--json"], cwd=d
    )
    report = json.loads(result.stdout)

    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))

    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), ProtobufDecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        messages = {}
        for _, channel, message, decoded in reader.iter_decoded_messages():
            messages.setdefault(channel.topic, []).append((message, decoded))
    messages.setdefault(SKIPPED, [])

    return {
        "report": report,
        "rows": rows,
        "header": header,
        "summary": summary,
        "messages": messages,
        "dropped": dropped,
        "truth": sim["truth"],
    }


def by_stamp(messages):
    table = {}
    for message, value in messages:
        assert message.log_time not in table, "two messages of one topic at one stamp"
        table[message.log_time] = value
    return table


def ok_rows(out):
    return [r for r in out["rows"] if r["status"] == "ok"]


def num(row, key):
    return float(row[key])


def csv_quaternion(row):
    return np.array([num(row, k) for k in ("qw", "qx", "qy", "qz")])


def quat_wxyz(q):
    return np.array([q.w, q.x, q.y, q.z])


def xyz(v):
    return {k: getattr(v, k) for k in "xyz"}


def unknown(message):
    """Fields of `message` (and of the messages in it) that its schema does not declare."""
    found = [f.field_number for f in unknown_fields.UnknownFieldSet(message)]
    for field, value in message.ListFields():
        if field.type == field.TYPE_MESSAGE:
            # `is_repeated` since protobuf 5.28, `label` before (and gone in 7).
            repeated = (
                field.is_repeated if hasattr(field, "is_repeated") else field.label == 3
            )
            values = value if repeated else [value]
            for v in values:
                found += unknown(v)
    return found


def quat_matrix(w, x, y, z):
    """The rotation matrix of a Hamilton unit quaternion."""
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot(axis, a):
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def body_to_world(yaw, pitch, roll):
    """B^T of eq. (2) (docs/conventions.md): Rz(yaw) Rx(pitch) Ry(-roll)."""
    return rot("z", yaw) @ rot("x", pitch) @ rot("y", -roll)


def wrap_deg(a):
    return (a + 180.0) % 360.0 - 180.0


# The file


def test_channels_have_their_schemas_and_encodings(out):
    summary = out["summary"]
    # Foxglove and gyrocal messages beside the ROS 2 one: no `ros2` profile is claimed.
    assert out["header"].profile == ""
    found = {}
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert channel.topic not in found, f"two channels on {channel.topic}"
        found[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
        assert schema.data, f"{channel.topic}: empty schema"
        if schema.encoding == "protobuf":
            fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
            package, _, name = schema.name.rpartition(".")
            assert any(
                f.package == package and any(m.name == name for m in f.message_type)
                for f in fds.file
            ), f"{channel.topic}: {schema.name} is not in its descriptor set"
        else:
            assert b"geometry_msgs/Pose" in schema.data
    assert found == CHANNELS


def test_every_message_decodes_against_its_schema(out):
    for topic, messages in out["messages"].items():
        for message, decoded in messages:
            assert message.publish_time == message.log_time
            if CHANNELS[topic][1] == "protobuf":
                assert unknown(decoded) == [], f"{topic}: fields its schema does not declare"
                assert decoded.SerializeToString() == message.data, topic
    stamps = {m.log_time for m, _ in out["messages"][POSE]}
    first = min(int(r["stamp_ns"]) for r in out["rows"])
    # The rig's messages once, at the first frame; every frame's annotations on every camera.
    for topic in RIG_TOPICS:
        (message, _), = out["messages"][topic]
        assert message.log_time == first, topic
    for c in CAMERAS:
        assert len(out["messages"][f"/gyrocal/{c}/annotations"]) == len(out["rows"])
    for topic in (SCENE, SPOT_POINTS):
        assert {m.log_time for m, _ in out["messages"][topic]} == stamps


def test_gyrocal_messages_describe_every_field(out):
    summary = out["summary"]
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        if not schema.name.startswith("gyrocal."):
            continue
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
        (f,) = [f for f in fds.file if f.package == "gyrocal"]
        comments = {tuple(loc.path): loc.leading_comments.strip() for loc in f.source_code_info.location}
        for i, m in enumerate(f.message_type):
            assert comments.get((4, i)), f"{m.name} has no description"
            for j, field in enumerate(m.field):
                # A comment of its own or of the group of fields it opens (`x_mm`, `y_mm`, ...).
                described = any(comments.get((4, i, 2, k)) for k in range(j, -1, -1))
                assert described, f"{m.name}.{field.name} has no description"


def test_file_is_indexed_with_statistics(out):
    summary = out["summary"]
    stats = summary.statistics
    assert stats is not None, "no statistics record"
    counts = {summary.channels[c].topic: n for c, n in stats.channel_message_counts.items()}
    read = {t: len(v) for t, v in out["messages"].items() if v}
    assert counts == read
    assert stats.message_count == sum(read.values())
    assert stats.channel_count == len(CHANNELS) == len(summary.channels)
    assert stats.schema_count == len(summary.schemas)
    stamps = [int(r["stamp_ns"]) for r in out["rows"]]
    assert (stats.message_start_time, stats.message_end_time) == (min(stamps), max(stamps))

    assert summary.chunk_indexes, "no chunk index"
    assert stats.chunk_count == len(summary.chunk_indexes)
    indexed = set()
    for chunk in summary.chunk_indexes:
        assert chunk.message_index_offsets, "a chunk without message indexes"
        assert chunk.message_index_length > 0
        indexed |= set(chunk.message_index_offsets)
    assert indexed == set(summary.channels)


# Frames


def test_every_frame_is_posed_or_skipped(out):
    rows, truth = out["rows"], out["truth"]
    poses = out["messages"][POSE]
    skipped = out["messages"][SKIPPED]
    assert len(poses) + len(skipped) == len(rows) == len(truth["frames"])
    assert len(skipped) == 1
    for topic in POSED_TOPICS:
        assert len(out["messages"][topic]) == len(poses), topic
    summary = out["report"]["summary"]
    assert summary["frames"] == len(rows)
    assert summary["posed"] == len(poses) == len(ok_rows(out)) == len(rows) - 1
    assert summary["incomplete"] == 1

    assert [int(r["frame"]) for r in rows] == [fr["frame"] for fr in truth["frames"]]
    assert [int(r["stamp_ns"]) for r in rows] == [fr["stamp_ns"] for fr in truth["frames"]]
    posed = {m.log_time for m, _ in poses}
    skipped_stamps = {m.log_time for m, _ in skipped}
    assert posed.isdisjoint(skipped_stamps)
    assert posed | skipped_stamps == {int(r["stamp_ns"]) for r in rows}


def test_skipped_frame_says_why(out):
    (message, skip), = out["messages"][SKIPPED]
    topic, stamp = out["dropped"]
    camera = topic.strip("/").split("/")[0]
    assert message.log_time == message.publish_time == stamp == stamp_ns(skip.timestamp)
    row = out["rows"][GAP_FRAME]
    assert skip.frame == int(row["frame"])
    assert camera in skip.reason
    # An incomplete frame is not searched for spots: every camera's list is there, empty.
    assert [c.camera for c in skip.cameras] == CAMERAS
    assert all(len(c.blobs) == 0 for c in skip.cameras)
    assert int(row["stamp_ns"]) == stamp
    assert row["status"] == skip.reason
    assert all(v == "" for k, v in row.items() if k not in ("frame", "stamp_ns", "status"))


def test_csv_agrees_with_mcap(out):
    m = out["messages"]
    transforms = by_stamp(m[TRANSFORM])
    poses = by_stamp(m[POSE])
    attitudes = by_stamp(m[ATTITUDE])
    spots = by_stamp(m[SPOTS])
    covariances = by_stamp(m[POSE_COVARIANCE])
    clouds = by_stamp(m[SPOT_POINTS])
    rows = ok_rows(out)
    stamps = [int(r["stamp_ns"]) for r in rows]
    for table in (transforms, poses, attitudes, spots, covariances, clouds):
        assert sorted(table) == stamps

    close = dict(rel=1e-9, abs=1e-12)
    for row, stamp in zip(rows, stamps):
        a = attitudes[stamp]
        assert stamp_ns(a.timestamp) == stamp and a.frame == int(row["frame"])
        for key in (
            "yaw_deg", "pitch_deg", "roll_deg",
            "yaw_std_arcsec", "pitch_std_arcsec", "roll_std_arcsec",
            "x_mm", "y_mm", "z_mm", "x_std_mm", "y_std_mm", "z_std_mm",
            "separation_mm", "chi2",
        ):
            assert getattr(a, key) == pytest.approx(num(row, key), **close), key
        # The rig gives the beams' separation: 2 degrees of freedom.
        assert a.chi2_dof == 2

        t = transforms[stamp]
        assert stamp_ns(t.timestamp) == stamp
        assert (t.parent_frame_id, t.child_frame_id) == ("world", "model")
        # The CSV's quaternion is B (world to body); the MCAP carries B^T, its conjugate.
        w, x, y, z = csv_quaternion(row)
        assert quat_wxyz(t.rotation) == pytest.approx([w, -x, -y, -z], abs=1e-9)
        # Millimetres in the CSV, metres in the MCAP.
        for k in "xyz":
            assert getattr(t.translation, k) == pytest.approx(num(row, f"{k}_mm") / 1000.0, **close)

        p = poses[stamp]
        assert stamp_ns(p.timestamp) == stamp and p.frame_id == "world"
        assert xyz(p.pose.position) == xyz(t.translation)
        assert list(quat_wxyz(p.pose.orientation)) == list(quat_wxyz(t.rotation))

        c = covariances[stamp]
        assert ros_stamp_ns(c.header.stamp) == stamp and c.header.frame_id == "world"
        position, orientation = c.pose.pose.position, c.pose.pose.orientation
        assert xyz(position) == xyz(t.translation)
        assert {k: getattr(orientation, k) for k in "wxyz"} == {
            k: getattr(t.rotation, k) for k in "wxyz"
        }

        s = spots[stamp]
        assert stamp_ns(s.timestamp) == stamp and s.frame == int(row["frame"])
        assert [sp.name for sp in s.spots] == SPOT_NAMES
        assert [sp.screen for sp in s.spots] == [1, 2, 1, 2]
        for sp in s.spots:
            want = [num(row, f"{sp.name}_{k}_mm") for k in "xyz"]
            assert [sp.x_mm, sp.y_mm, sp.z_mm] == pytest.approx(want, **close)
            cov = np.array(sp.covariance_mm2).reshape(3, 3)
            np.testing.assert_allclose(cov, cov.T, rtol=1e-12)
            assert np.linalg.eigvalsh(cov).min() > 0.0
            # Each view names a camera of the spot's screen and one of its blobs.
            cams = {c.camera: c for c in s.cameras}
            for v in sp.views:
                assert v.blob < len(cams[v.camera].blobs)
        assert [c.camera for c in s.cameras] == CAMERAS

        # The spots in 3D, in metres, as float32.
        cloud = clouds[stamp]
        assert cloud.frame_id == "world" and cloud.point_stride == 12
        pts = np.frombuffer(cloud.data, dtype="<f4").reshape(-1, 3)
        want = np.array([[num(row, f"{n}_{k}_mm") / 1000.0 for k in "xyz"] for n in SPOT_NAMES])
        np.testing.assert_allclose(pts, want, atol=1e-6)


def test_rig_transforms_place_the_cameras_and_screens(out, sim):
    (_, tf), = out["messages"][RIG_TRANSFORMS]
    children = [t.child_frame_id for t in tf.transforms]
    assert children == [*CAMERAS, "screen1", "screen2"]
    assert all(t.parent_frame_id == "world" for t in tf.transforms)
    for t in tf.transforms:
        assert np.linalg.norm(quat_wxyz(t.rotation)) == pytest.approx(1.0, abs=1e-12)
    # Each camera's optical axis (z of its frame) points at the screen it watches.
    screens = {t.child_frame_id: t for t in tf.transforms if t.child_frame_id.startswith("screen")}
    for t in tf.transforms[:4]:
        z_axis = quat_matrix(*quat_wxyz(t.rotation))[:, 2]
        to_screen = [
            np.array(list(xyz(s.translation).values())) - np.array(list(xyz(t.translation).values()))
            for s in screens.values()
        ]
        cosines = [z_axis @ d / np.linalg.norm(d) for d in to_screen]
        assert max(cosines) > 0.8, f"{t.child_frame_id} looks at neither screen"


def test_camera_calibrations_and_annotations(out):
    rows = {int(r["stamp_ns"]): r for r in out["rows"]}
    for c in CAMERAS:
        (_, cal), = out["messages"][f"/gyrocal/{c}/calibration"]
        assert cal.frame_id == c and cal.distortion_model == "plumb_bob"
        # Foxglove's schema names the matrices K, P and the distortion D.
        assert len(cal.K) == 9 and len(cal.P) == 12 and len(cal.D) == 5
        assert cal.K[0] > 0 and cal.K[4] > 0 and cal.K[8] == 1.0
        assert 0 < cal.K[2] < cal.width and 0 < cal.K[5] < cal.height
        for message, ann in out["messages"][f"/gyrocal/{c}/annotations"]:
            assert stamp_ns(ann.timestamp) == message.log_time
            posed = rows[message.log_time]["status"] == "ok"
            # Reprojected spots on a posed frame lie on the circles of their blobs.
            for p in ann.points:
                cx = (p.points[0].x + p.points[1].x) / 2
                cy = (p.points[2].y + p.points[3].y) / 2
                d = min(math.hypot(cx - b.position.x, cy - b.position.y) for b in ann.circles)
                assert d < 1.0, f"{c}: a reprojection {d:.2f} px from every blob"
            assert len(ann.texts) == len(ann.points)
            if not posed:
                assert not ann.points


def test_quaternions_are_unit_and_match_the_euler_angles(out):
    for row in ok_rows(out):
        q = csv_quaternion(row)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-9)
        assert q[0] >= 0.0
        yaw, pitch, roll = (math.radians(num(row, k)) for k in ("yaw_deg", "pitch_deg", "roll_deg"))
        # B = q (world to body); B^T from eq. (2)'s factorisation.
        np.testing.assert_allclose(quat_matrix(*q).T, body_to_world(yaw, pitch, roll), atol=1e-8)
    for topic in (TRANSFORM, POSE):
        for _, v in out["messages"][topic]:
            q = v.rotation if topic == TRANSFORM else v.pose.orientation
            assert np.linalg.norm(quat_wxyz(q)) == pytest.approx(1.0, abs=1e-9)
    for _, c in out["messages"][POSE_COVARIANCE]:
        o = c.pose.pose.orientation
        assert math.sqrt(o.w**2 + o.x**2 + o.y**2 + o.z**2) == pytest.approx(1.0, abs=1e-9)


def test_covariance_is_symmetric_positive_definite(out):
    rows = {int(r["stamp_ns"]): r for r in ok_rows(out)}
    for message, c in out["messages"][POSE_COVARIANCE]:
        assert len(c.pose.covariance) == 36
        cov = np.array(c.pose.covariance, dtype=float).reshape(6, 6)
        assert np.all(np.isfinite(cov))
        np.testing.assert_allclose(cov, cov.T, rtol=1e-12, atol=0.0)
        assert np.linalg.eigvalsh(cov).min() > 0.0
        np.linalg.cholesky(cov)
        # Position in m^2: the CSV's standard deviations are in mm.
        row = rows[message.log_time]
        for i, k in enumerate("xyz"):
            assert math.sqrt(cov[i, i]) * 1000.0 == pytest.approx(num(row, f"{k}_std_mm"), rel=1e-8)


def test_attitude_agrees_with_truth(out):
    truth = {fr["stamp_ns"]: fr for fr in out["truth"]["frames"]}
    rows = ok_rows(out)
    assert rows, "no frame has a pose"
    for row in rows:
        fr = truth[int(row["stamp_ns"])]
        assert fr["frame"] == int(row["frame"])
        for name, true in zip(("yaw", "pitch", "roll"), fr["angles_rad"]):
            std_deg = num(row, f"{name}_std_arcsec") / 3600.0
            assert 0.0 < std_deg < 0.1, f"{name}: std {std_deg} deg"
            error = wrap_deg(num(row, f"{name}_deg") - math.degrees(true))
            assert abs(error) <= SIGMAS * std_deg, (
                f"frame {row['frame']}: {name} off by {error * 3600:.2f} arcsec, "
                f"std {std_deg * 3600:.2f} arcsec"
            )
        for k, true in zip("xyz", fr["position_mm"]):
            std = num(row, f"{k}_std_mm")
            assert 0.0 < std < 10.0
            assert abs(num(row, f"{k}_mm") - true) <= SIGMAS * std, f"frame {row['frame']}: {k}"


# The command


def test_refuses_existing_outputs_without_force(sim, tmp_path):
    mcap_path, csv_path = tmp_path / "att.mcap", tmp_path / "att.csv"
    args = ["attitude", sim["rig"], sim["recording"], "-o", mcap_path]
    first = run_gyrocal([*args, "--json"], cwd=tmp_path)
    report = json.loads(first.stdout)
    frames = len(sim["truth"]["frames"])
    assert report["summary"]["frames"] == frames
    assert report["summary"]["posed"] == frames
    assert Path(report["mcap"]) == mcap_path and Path(report["csv"]) == csv_path
    with open(csv_path, newline="") as f:
        assert len(list(csv.DictReader(f))) == frames
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert sorted(before) == ["att.csv", "att.mcap"]

    again = run_gyrocal([*args, "--quiet"], cwd=tmp_path, check=False)
    assert again.returncode != 0
    assert "already exists" in again.stderr and "--force" in again.stderr
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before

    # The CSV alone is enough to refuse, before the MCAP is written.
    mcap_path.unlink()
    alone = run_gyrocal([*args, "--quiet"], cwd=tmp_path, check=False)
    assert alone.returncode != 0 and "att.csv" in alone.stderr
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == {"att.csv": before["att.csv"]}

    forced = run_gyrocal([*args, "--quiet", "--force"], cwd=tmp_path)
    assert "wrote" in forced.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["att.csv", "att.mcap"]
