"""The live view: `gyrocal attitude --live` serves the Foxglove WebSocket protocol (the Foxglove
SDK's server) while it runs. A client here connects as the Foxglove app would, subscribes to
every channel it is offered and counts what arrives; the files written meanwhile must equal
those of the same run without --live.

GYROCAL_BIN names the command line (scripts/test.sh sets it).
"""

import asyncio
import json
import re
import struct
import subprocess

import pytest
from mcap.reader import make_reader
from websockets.asyncio.client import connect

from test_attitude_output import gyrocal_bin, run_gyrocal

SIM_ARGS = ["--bin", "4", "--duration-s", "3", "--rate-hz", "50", "--frames-per-marker", "0"]
URL = re.compile(r"live view: (ws://\S+)")
# Server-to-client binary opcode of a message (Foxglove WebSocket protocol).
MESSAGE_DATA = 1


def file_channels(path):
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return {
        c.topic: (summary.schemas[c.schema_id].name, c.message_encoding)
        for c in summary.channels.values()
    }


async def watch(url):
    """Subscribes to every advertised channel until the server closes; returns the
    advertisements (by channel id) and the number of messages received per channel id."""
    channels, counts, subscribed = {}, {}, 0
    async with connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        async for frame in ws:
            if isinstance(frame, bytes):
                assert frame[0] == MESSAGE_DATA, f"binary opcode {frame[0]}"
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                assert log_time > 0
                counts[sub] = counts.get(sub, 0) + 1
                continue
            op = json.loads(frame)
            if op["op"] == "advertise":
                subs = []
                for c in op["channels"]:
                    channels[c["id"]] = c
                    subscribed += 1
                    subs.append({"id": c["id"], "channelId": c["id"]})
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    return channels, counts


def test_live_streams_every_channel_and_changes_no_file(tmp_path):
    run_gyrocal(["simulate", "-o", tmp_path / "sim.mcap", *SIM_ARGS], cwd=tmp_path)
    rig, rec = tmp_path / "sim.rig.toml", tmp_path / "sim.mcap"
    run_gyrocal(["attitude", rig, rec, "-o", tmp_path / "plain.mcap", "--quiet"], cwd=tmp_path)

    live_dir = tmp_path / "live"
    live_dir.mkdir()
    args = [gyrocal_bin(), "attitude", rig, rec, "-o", live_dir / "plain.mcap", "--quiet",
            "--live", "127.0.0.1:0", "--live-wait-s", "60"]
    with subprocess.Popen(args, cwd=tmp_path, stderr=subprocess.PIPE, stdout=subprocess.PIPE,
                          text=True) as proc:
        try:
            line = proc.stderr.readline()
            m = URL.search(line)
            assert m, f"no live view address on stderr: {line!r}"
            url = m[1]
            assert url.startswith("ws://127.0.0.1:"), "the live view listens on loopback"
            channels, counts = asyncio.run(asyncio.wait_for(watch(url), timeout=300))
            stderr = proc.stderr.read()
            assert proc.wait(timeout=300) == 0, stderr
        finally:
            proc.kill()

    # Every channel of the file was offered, with the file's schema and encoding...
    offered = {c["topic"]: (c["schemaName"], c["encoding"]) for c in channels.values()}
    assert offered == file_channels(tmp_path / "plain.mcap")
    # ... and at least one message of each arrived (the rig's are sent again every second).
    silent = sorted(c["topic"] for i, c in channels.items() if not counts.get(i))
    assert not silent, f"no message on {silent}"
    # The files are those of the same run without --live.
    for name in ["plain.mcap", "plain.csv"]:
        assert (live_dir / name).read_bytes() == (tmp_path / name).read_bytes(), name
