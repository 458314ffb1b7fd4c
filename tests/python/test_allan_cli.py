"""The command line and the Python bindings report one Allan deviation of the gyro's residual.

A recording simulated by the CLI (a tactical gyro) loses every image of a fifth of a second in
its middle, a gap the fit leaves out; `gyrocal calibrate-gyro --json` and
`gyrocal.calibrate_gyro` on the same frames (read with `gyrocal.read_recording`) must give the
same averaging times and the same deviations. Both take the longest run of the residuals
without a gap: chaining the residuals across the gap would shift every averaging time.

The CLI is taken from GYROCAL_BIN (scripts/test.sh sets it).
"""

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

import gyrocal
from test_attitude_output import run_gyrocal

# 4 s at 100 Hz, binned 4 x 4 (the fit of 22 parameters needs a few seconds of motion).
SIM_ARGS = ["--bin", "4", "--duration-s", "4", "--rate-hz", "100", "--frames-per-marker", "0",
            "--gyro", "tactical", "--seed", "3"]
# Frames whose images are all left out: 0.2 s, longer than the fit's 0.1 s interval limit.
GAP = range(150, 170)
# The CLI and Python build the attitude samples from one pose by different routes (the
# pipeline's matrix and covariance, and the Euler angles and their covariance the bindings
# take), which differ by rounding only: the curves agree to a few 1e-12 (the longest averaging
# time, from the fewest differences, the least). Chaining across the gap, or another interval,
# would move them by percents.
RTOL = 1e-11


def drop_images(source, target, frames):
    """Copies the recording without any camera image of the image stamps numbered `frames`."""
    with open(source, "rb") as f, open(target, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        image_topics = {
            c.topic
            for c in summary.channels.values()
            if summary.schemas[c.schema_id].name == "sensor_msgs/msg/Image"
        }
        stamps = sorted({m.log_time for _, c, m in reader.iter_messages(topics=sorted(image_topics))})
        dropped = {stamps[i] for i in frames}
        writer = Writer(out)
        writer.start()
        schema_ids = {
            sid: writer.register_schema(s.name, s.encoding, s.data)
            for sid, s in summary.schemas.items()
        }
        channel_ids = {
            cid: writer.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id], c.metadata)
            for cid, c in summary.channels.items()
        }
        for _, channel, message in reader.iter_messages(log_time_order=True):
            if channel.topic in image_topics and message.log_time in dropped:
                continue
            writer.add_message(channel_ids[channel.id], message.log_time, message.data,
                               message.publish_time, message.sequence)
        writer.finish()


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("allan")
    run_gyrocal(["simulate", "-o", d / "sim.mcap", "--quiet", *SIM_ARGS], cwd=d)
    drop_images(d / "sim.mcap", d / "gap.mcap", GAP)
    return d / "sim.rig.toml", d / "gap.mcap"


def test_cli_and_python_give_one_allan_curve(recording, tmp_path):
    rig, path = recording
    out = run_gyrocal(["calibrate-gyro", rig, path, "--json", "--quiet"], cwd=tmp_path)
    cli = json.loads(out.stdout)
    assert cli["report"]["intervals_skipped"] >= 1, "the gap must be left out of the fit"
    rec = gyrocal.read_recording(path, rig=rig)
    gaps = np.diff(rec["t"])
    assert gaps.max() > 0.1, "the recording must have a gap"
    cal = gyrocal.calibrate_gyro(rec["t"], rec["euler"], rec["gyro_t"], rec["gyro"], euler_cov=rec["euler_cov"])
    taus, adev = cal.allan
    allan = cli["allan"]
    assert allan is not None, "the longest run is long enough for the noise fit"
    cli_taus = np.array(allan["taus_s"])
    cli_adev = np.array(allan["adev_rad_s"])
    assert cli_taus.shape == taus.shape and cli_adev.shape == adev.shape
    # The first averaging time is the run's mean interval: the attitude's 0.01 s, not chained
    # across the gap.
    assert abs(taus[0] - 0.01) < 1e-9
    np.testing.assert_allclose(taus, cli_taus, rtol=RTOL, atol=0)
    np.testing.assert_allclose(adev, cli_adev, rtol=RTOL, atol=0)
