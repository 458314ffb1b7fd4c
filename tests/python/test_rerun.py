"""rerun reads gyrocal's files: `rerun mcap convert` (the `rerun-sdk` package's command line)
turns the demo's recording and its attitude output into rerun recordings, and `rerun rrd print`
lists what each topic became. Every channel of ours must become rerun archetypes (a transform,
a pinhole, points, an image) or, for gyrocal's own messages, fields rerun decoded from their
schema: none may be left as raw bytes.

GYROCAL_BIN names the command line (scripts/test.sh sets it).
"""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from test_attitude_output import gyrocal_bin

CAMERAS = ["cam1", "cam2", "cam3", "cam4"]
# Columns rerun's importer gives every channel, or a channel it could not decode (raw bytes).
BOOKKEEPING = ("McapChannel", "McapSchema", "McapStatistics", "RecordingInfo")
RAW = "McapMessage"
CHUNK = re.compile(r"^Chunk\(\S+\) with (\d+) rows \(.*?\) - (\S+) - data columns: \[(.*)\]$")


def rerun_bin():
    found = shutil.which("rerun", path=str(Path(sys.executable).parent))
    if not found:
        pytest.fail("the `rerun` command is missing: pip install 'rerun-sdk>=0.41,<0.42'")
    return found


def run(args, **kw):
    result = subprocess.run(args, capture_output=True, text=True, timeout=300, **kw)
    if result.returncode != 0:
        pytest.fail(f"{' '.join(map(str, args))}: exit {result.returncode}\n{result.stderr}")
    return result


def archetypes(mcap, tmp):
    """Per entity (topic), the rerun archetypes of its columns and their row counts."""
    rrd = tmp / (mcap.stem + ".rrd")
    run([rerun_bin(), "mcap", "convert", mcap, "-o", rrd])
    printed = run([rerun_bin(), "rrd", "print", rrd]).stdout
    found = {}
    for line in printed.splitlines():
        m = CHUNK.match(line.strip())
        if not m:
            continue
        rows, entity, columns = int(m[1]), m[2], m[3].split()
        kinds = {c.split(":")[0] for c in columns} - set(BOOKKEEPING)
        for k in kinds:
            found.setdefault(entity, {}).setdefault(k, 0)
            found[entity][k] += rows
    assert found, f"rerun rrd print listed nothing:\n{printed[:2000]}"
    return found


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    d = tmp_path_factory.mktemp("demo")
    result = subprocess.run(
        [gyrocal_bin(), "demo", "--duration-s", "2", "--rate-hz", "50", "--keep", d, "--quiet"],
        capture_output=True, text=True, timeout=600,
    )
    assert result.returncode == 0, result.stderr
    return d


def not_raw(found, entity):
    kinds = found.get(entity)
    assert kinds, f"{entity}: not in the rerun recording"
    assert RAW not in kinds and kinds, f"{entity}: left as raw bytes ({sorted(kinds)})"
    return kinds


def test_rerun_draws_the_attitude_output(demo, tmp_path):
    found = archetypes(demo / "demo.attitude.mcap", tmp_path)
    ours = [e for e in found if e.startswith("/gyrocal/")]
    assert len(ours) >= 19, sorted(found)
    for entity in ours:
        not_raw(found, entity)
    # The model's transform per posed frame; the rig's tree: world to each camera and screen.
    posed = found["/gyrocal/model/transform"]["Transform3D"]
    assert posed > 20
    assert found["/gyrocal/rig/transforms"]["Transform3D"] == len(CAMERAS) + 2
    assert found["/gyrocal/model/pose"]["InstancePoses3D"] == posed
    # Each camera's calibration as a pinhole, in its frame.
    for c in CAMERAS:
        assert found[f"/gyrocal/{c}/calibration"]["Pinhole"] == 1
    # The spots of every posed frame, and the screens, as points.
    assert found["/gyrocal/spots/points"]["Points3D"] == posed
    assert found["/gyrocal/rig/screens"]["Points3D"] == 1
    # gyrocal's own messages, decoded from their protobuf schemas into fields.
    assert found["/gyrocal/attitude"]["gyrocal.Attitude"] == posed
    assert found["/gyrocal/spots"]["gyrocal.Spots"] == posed


def test_rerun_shows_the_recordings_images(demo, tmp_path):
    found = archetypes(demo / "demo.mcap", tmp_path)
    for entity in found:
        if entity != "/__mcap_properties":
            not_raw(found, entity)
    for c in CAMERAS:
        kinds = found[f"/{c}/image"]
        # rerun 0.41 takes every single-channel sensor_msgs/Image (mono8 and mono16 too) for a
        # depth image; it still draws it as an image.
        assert {"Image", "DepthImage"} & set(kinds), f"/{c}/image: {sorted(kinds)}"
    assert "Scalars" in found["/imu"]
    assert found["/calibration/marker"]["gyrocal_msgs.msg.LitMarker"] > 10
