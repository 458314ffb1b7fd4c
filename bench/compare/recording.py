"""Reading recordings: gyrocal_mcap (through `peers read`, which opens the file and
decodes every message of the chosen topics into its typed value) against the Python `mcap`
reader with `mcap-ros2-support` decoding the same messages (`iter_decoded_messages`).

Two streams: `sensor_msgs/msg/Imu` (many small messages), in a file holding only the gyro's
topic (copied, messages unchanged, from a simulated recording with the Python `mcap` writer:
zstd chunks of 1 MiB), and `sensor_msgs/msg/Image` (a few large messages), the four cameras of
the default simulated recording (zstd chunks written by gyrocal).
"""

from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory

from common import best_time, run_json, warm


def copy_topic(src, dst, topic):
    """Writes the messages of `topic` in `src` into a new MCAP file `dst`, bytes unchanged."""
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        reader = make_reader(fin)
        writer = Writer(fout)
        writer.start(profile="ros2", library="gyrocal bench/compare")
        ids = {}
        count = 0
        for schema, channel, message in reader.iter_messages(topics=[topic]):
            if channel.id not in ids:
                sid = writer.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, sid, channel.metadata
                )
            writer.add_message(
                ids[channel.id],
                log_time=message.log_time,
                publish_time=message.publish_time,
                data=message.data,
                sequence=message.sequence,
            )
            count += 1
        writer.finish()
    if count == 0:
        raise RuntimeError(f"{src}: no message on {topic}")
    return count


def python_read(path, topics):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        n = 0
        for _schema, _channel, _message, decoded in reader.iter_decoded_messages(topics=topics):
            n += 1
        return n


def compare(peers, path, topics, repeat):
    warm(path)
    ours = run_json(
        [peers, "read", path, *[a for t in topics for a in ("--topic", t)], "--repeat", str(repeat)]
    )
    t_py, n_py = best_time(lambda: python_read(path, topics), repeat)
    if n_py != ours["messages"]:
        raise RuntimeError(
            f"{path}: the Python reader decoded {n_py} messages, gyrocal {ours['messages']}"
        )
    return {
        "messages": n_py,
        "payload_mib": ours["payload_bytes"] / 2**20,
        "ours_s": ours["seconds"],
        "python_s": t_py,
        "ours_us_per_message": ours["us_per_message"],
        "python_us_per_message": 1e6 * t_py / n_py,
        "speed_ratio": t_py / ours["seconds"],
    }


def run(peers, gyro_recording, gyro_topic, imu_file, image_recording, image_topics, repeat=3):
    copy_topic(gyro_recording, imu_file, gyro_topic)
    return {
        "imu": compare(peers, imu_file, [gyro_topic], repeat),
        # One pass over gigabytes of images is long enough to time on its own.
        "image": compare(peers, image_recording, image_topics, 1),
    }
