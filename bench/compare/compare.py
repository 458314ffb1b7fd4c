"""Runs every comparison of docs/benchmarks.md in one process, prints the table of ratios and
writes it (Markdown) with the raw results (JSON). Called by run.sh, which builds the tools and
the venv; to rerun a part by hand:

    python bench/compare/compare.py --gyrocal BIN --peers BIN --work DIR --out TABLE.md \
        [--only calibration triangulation spots recording gyro pipeline]
"""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

ALL = ["calibration", "triangulation", "spots", "recording", "gyro", "pipeline"]


def simulate(gyrocal, out, *extra):
    if not os.path.exists(out):
        common.run_quiet([gyrocal, "simulate", "-o", out, "--quiet", *extra])
    with open(out[: -len(".mcap")] + ".truth.json") as f:
        return json.load(f)


def pipeline(gyrocal, work, recording, truth, repeat=3):
    """`gyrocal attitude` on a recording (its file in the page cache): the best of `repeat`."""
    rig = recording[: -len(".mcap")] + ".rig.toml"
    out = os.path.join(work, "attitude.mcap")
    runs = [
        common.run_json([gyrocal, "attitude", rig, recording, "-o", out, "--json", "--force"])
        for _ in range(max(1, repeat))
    ]
    res = min(runs, key=lambda r: r["seconds"])
    frames = len(truth["frames"])
    duration = frames / truth["options"]["rate_hz"]
    return {
        "frames": res["summary"]["frames"],
        "posed": res["summary"]["posed"],
        "recording_s": duration,
        "wall_s": res["seconds"],
        "realtime_factor": duration / res["seconds"],
        "peak_rss_mib": res.get("peak_rss_bytes", 0) / 2**20,
    }


def fmt(x, digits=3):
    if x is None:
        return "-"
    if abs(x) >= 100:
        return f"{x:.0f}"
    return f"{x:.{digits}g}"


def verdict(ok):
    return "met" if ok else "**missed**"


def table(results, info, command):
    lines = [
        f"Machine: {info['cpu']}, {info['cores']} cores, {info['memory_gib']} GiB, {info['os']}, "
        f"Python {info['python']}; {info['date_utc']}; load average at the start "
        f"{info['load_start']}, at the end {info['load_end']}.",
        f"Peers: {info['peers']}. Command: `{command}`",
        "",
        "| comparison | gyrocal | peer | ratio (peer time / gyrocal time) | target | |",
        "|---|---|---|---|---|---|",
    ]
    r = results.get("calibration")
    if r:
        for row in r["rows"]:
            # "Equal" RMS: within 0.1 %, far below what either fit could resolve.
            ok = row["speed_ratio"] >= 3 and row["ours_rms_px"] <= row["opencv_rms_px"] * 1.001
            lines.append(
                f"| calibration, {row['data']} ({row['points']} points) | "
                f"{fmt(row['ours_ms'])} ms, RMS {row['ours_rms_px']:.4f} px | "
                f"OpenCV calibrateCamera {fmt(row['opencv_ms'])} ms, RMS {row['opencv_rms_px']:.4f} px | "
                f"{fmt(row['speed_ratio'])} | >= 3, RMS <= | {verdict(ok)} |"
            )
    r = results.get("triangulation")
    if r:
        cv = r["opencv"]
        for m in ("optimal", "linear"):
            ratio = r[f"speed_ratio_{m}"]
            lines.append(
                f"| triangulation, {r['spots']} spots, 2 cameras, Python API, {m} | "
                f"{fmt(r[m]['ns_per_spot'])} ns/spot, RMS {r[m]['rms_error_mm']:.4f} mm | "
                f"OpenCV undistortPoints + triangulatePoints {fmt(cv['ns_per_spot'])} ns/spot, "
                f"RMS {cv['rms_error_mm']:.4f} mm | {fmt(ratio)} | >= 50 | {verdict(ratio >= 50)} |"
            )
    r = results.get("spots")
    if r:
        cv = r["opencv"]
        size = f"{r['images']} images {r['width']} x {r['height']} x {8 * r['bytes_per_pixel']} bit"
        for name, what in (("pipeline", "pipeline options (Gaussian fit)"), ("fixed_moments", "fixed background, moments")):
            o = r[name]
            lines.append(
                f"| spot detection, {size}, 1 core, {what} | {fmt(o['ms_per_image'])} ms/image, "
                f"{fmt(o['gb_per_s'])} GB/s, RMS {o['rms_px']:.4f} px ({o['matched']}/{r['true_spots']}) | "
                f"OpenCV threshold + connectedComponentsWithStats + moments {fmt(cv['ms_per_image'])} ms/image, "
                f"RMS {cv['rms_px']:.4f} px ({cv['matched']}/{r['true_spots']}) | {fmt(o['speed_ratio'])} | >= 5 | "
                f"{verdict(o['speed_ratio'] >= 5)} |"
            )
        for name in ("pipeline", "fixed_moments"):
            o = r[name]
            lines.append(
                f"| spot detection vs memory read bandwidth, {name.replace('_', ' ')} | {fmt(o['gb_per_s'])} GB/s | "
                f"one-core sum of 256 MiB: {fmt(r['bandwidth_gb_s'])} GB/s | "
                f"{fmt(o['fraction_of_bandwidth'])} of the bandwidth | >= 0.5 | "
                f"{verdict(o['fraction_of_bandwidth'] >= 0.5)} |"
            )
    r = results.get("recording")
    if r:
        for key, what, target in (("imu", "sensor_msgs/msg/Imu", 30), ("image", "sensor_msgs/msg/Image", 1)):
            o = r[key]
            lines.append(
                f"| reading + decoding, {o['messages']} {what} ({fmt(o['payload_mib'])} MiB) | "
                f"{fmt(o['ours_us_per_message'])} us/message | mcap + mcap-ros2-support "
                f"{fmt(o['python_us_per_message'])} us/message | {fmt(o['speed_ratio'])} | >= {target} | "
                f"{verdict(o['speed_ratio'] >= target)} |"
            )
    r = results.get("gyro")
    if r:
        lines.append(
            f"| gyro calibration, {r['seconds_of_data'] / 3600:g} h of {r['gyro_samples']} gyro + "
            f"{r['attitude_samples']} attitude samples, Python API | {fmt(r['wall_s'])} s wall "
            f"({fmt(r['cpu_s'])} s CPU), NSE {r['nse_22']:.1f} (22 expected) | - | - | < 10 s on "
            f"{r['cores']} cores | {verdict(r['wall_s'] < 10)} |"
        )
    r = results.get("pipeline")
    if r:
        spots = results.get("spots")
        for key, what in (("none", "uncompressed chunks"), ("lz4", "lz4 chunks"), ("zstd", "zstd chunks (the simulator's default)")):
            o = r.get(key)
            if not o:
                continue
            head = (
                f"| whole pipeline (`gyrocal attitude`), default rig, 4 cameras at 200 Hz, {what}, "
                f"{o['frames']} frames ({fmt(o['recording_s'])} s) | {fmt(o['wall_s'])} s, {o['posed']} posed"
            )
            floor = o.get("floor")
            floor_note = ""
            if floor:
                floor_note = (
                    f"; the codec alone on every chunk, {floor['threads']} threads: "
                    f"{fmt(floor['seconds'])} s ({fmt(o['recording_s'] / floor['seconds'])} x real time)"
                )
            if key == "zstd" and floor and spots:
                # Detection of every image with the pipeline's options, spread over the cores:
                # its one-core time per image, measured above on one camera's images.
                detection_s = spots["pipeline"]["ms_per_image"] * 1e-3 * o["images"] / info["cores"]
                bound = floor["seconds"] + detection_s
                ratio = bound / o["wall_s"]
                lines.append(
                    f"{head} | floor + detection {fmt(bound)} s (libzstd on every chunk "
                    f"{fmt(floor['seconds'])} s on {floor['threads']} threads + detection "
                    f"{fmt(detection_s)} s on {info['cores']} cores) | {fmt(ratio)} | >= 0.8 (within "
                    f"1.25 x the bound) | {verdict(ratio >= 0.8)} |"
                )
            else:
                target = {"none": 3, "lz4": 1.8}[key]
                lines.append(
                    f"{head}{floor_note} | real time | {fmt(o['realtime_factor'])} x real time | "
                    f">= {target} | {verdict(o['realtime_factor'] >= target)} |"
                )
    return "\n".join(lines) + "\n"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--gyrocal", required=True, help="the release gyrocal binary")
    p.add_argument("--peers", required=True, help="the peers benchmark binary (gyrocal-io)")
    p.add_argument("--work", required=True, help="directory for the simulated recordings")
    p.add_argument("--out", required=True, help="Markdown table to write (JSON beside it)")
    p.add_argument("--only", nargs="+", choices=ALL, default=ALL)
    p.add_argument("--command", default="bench/compare/run.sh", help="command shown in the table")
    a = p.parse_args()
    os.makedirs(a.work, exist_ok=True)
    info = common.machine()
    info["load_start"] = info.pop("load")
    from importlib.metadata import version

    info["peers"] = ", ".join(
        f"{p} {version(p)}"
        for p in ("opencv-python-headless", "numpy", "mcap", "mcap-ros2-support")
    )
    results = {}

    def write():
        info["load_end"] = [round(x, 2) for x in os.getloadavg()]
        text = table(results, info, a.command)
        with open(a.out, "w") as f:
            f.write(text)
        with open(os.path.splitext(a.out)[0] + ".json", "w") as f:
            json.dump({"machine": info, "results": results}, f, indent=1)
        return text

    def step(name, fn):
        if name in a.only:
            t0 = time.perf_counter()
            print(f"==> {name}", file=sys.stderr, flush=True)
            results[name] = fn()
            print(f"    {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
            # The table so far, so that an interrupted run keeps what it measured.
            write()

    sim = os.path.join(a.work, "default.mcap")
    needs_sim = {"spots", "recording", "pipeline"} & set(a.only)
    truth = simulate(a.gyrocal, sim, "--frames-per-marker", "0") if needs_sim else None

    import calibration  # noqa: E402 (after the path is set)
    import gyro
    import recording
    import spots
    import triangulation

    step("calibration", calibration.run)
    step("triangulation", triangulation.run)

    def spot_step():
        camera = truth["cameras"][0]["id"]
        stack = os.path.join(a.work, f"{camera}.npy")
        rig = sim[: -len(".mcap")] + ".rig.toml"
        export = common.run_json([a.peers, "export-images", rig, sim, camera, "200", stack])
        return spots.run(a.peers, stack, export, sim[: -len(".mcap")] + ".truth.json", camera)

    step("spots", spot_step)

    def recording_step():
        imu_sim = os.path.join(a.work, "imu-source.mcap")
        imu_truth = simulate(
            a.gyrocal, imu_sim, "--frames-per-marker", "0", "--bin", "8", "--duration-s", "60",
            "--rate-hz", "10", "--gyro", "tactical", "--gyro-rate-hz", "1000",
        )
        topics = [c["topic"] for c in truth["cameras"]]
        return recording.run(
            a.peers, imu_sim, imu_truth["gyro"]["topic"], os.path.join(a.work, "imu.mcap"), sim, topics
        )

    step("recording", recording_step)
    def pipeline_step():
        # 2 s of the default rig, the same motion, with each chunk compression; for the
        # compressed ones, the floor: their chunks decompressed by the codec alone on every core.
        res = {}
        for compression in ("none", "lz4", "zstd"):
            path = os.path.join(a.work, f"pipeline-{compression}.mcap")
            t = simulate(
                a.gyrocal, path, "--frames-per-marker", "0", "--duration-s", "2",
                "--compression", compression,
            )
            common.warm(path)
            o = pipeline(a.gyrocal, a.work, path, t)
            o["images"] = len(t["frames"]) * len(t["cameras"])
            if compression != "none":
                o["floor"] = common.run_json([a.peers, "decompress", path, "--repeat", "3"])
            res[compression] = o
        return res

    step("pipeline", pipeline_step)
    # Last: the longest, and the one whose target depends on another module's work.
    step("gyro", gyro.run)

    print(write())
    print(f"table written to {a.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
