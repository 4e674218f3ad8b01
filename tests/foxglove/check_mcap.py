#!/usr/bin/env python3
"""Checks a run's MCAP files with the Python `mcap` reader and the protobuf decoder, as Foxglove's
data model sees them: every message of every recording and results file decodes with the schema
embedded in the file, images and grids have consistent sizes, the results' grids carry the
colour fields and share the recording's log times, and every topic the Foxglove layout names
exists.

    pip install mcap mcap-protobuf-support
    python3 tests/foxglove/check_mcap.py RUN_DIR [docs/foxglove-layout.json]
"""

import json
import sys
from collections import Counter
from pathlib import Path

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

RECORDING_TOPICS = {
    "/lidar/points": "foxglove.PointCloud",
    "/camera/image": "foxglove.RawImage",
    "/camera/label": "foxglove.RawImage",
    "/camera/label_color": "foxglove.RawImage",
    "/camera/depth": "foxglove.RawImage",
    "/camera/calibration": "foxglove.CameraCalibration",
    "/tf": "foxglove.FrameTransforms",
    "/pose": "foxglove.PoseInFrame",
    "/bev/truth": "foxglove.Grid",
}
RESULTS_TOPICS = ["/bev/pseudo_label", "/bev/uncertainty", "/bev/truth"]
BYTES_PER_PIXEL = {"rgb8": 3, "mono8": 1, "32FC1": 4}


def fail(message):
    print(f"check_mcap: {message}", file=sys.stderr)
    sys.exit(1)


def read(path):
    """(topic, schema name, log time, decoded message) of every message."""
    out = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            out.append((channel.topic, schema.name, message.log_time, decoded))
    if not out:
        fail(f"{path}: no messages")
    return out


def check_image(path, topic, m):
    if m.encoding not in BYTES_PER_PIXEL:
        fail(f"{path}: {topic}: encoding {m.encoding}")
    if m.step != m.width * BYTES_PER_PIXEL[m.encoding] or len(m.data) != m.step * m.height:
        fail(f"{path}: {topic}: {len(m.data)} bytes for {m.width} x {m.height} {m.encoding}, step {m.step}")


def check_grid(path, topic, m, colours):
    names = [f.name for f in m.fields]
    if m.cell_stride < 1 or m.row_stride != m.column_count * m.cell_stride:
        fail(f"{path}: {topic}: row stride {m.row_stride}, {m.column_count} columns of {m.cell_stride} bytes")
    if len(m.data) % m.row_stride != 0 or len(m.data) == 0:
        fail(f"{path}: {topic}: {len(m.data)} bytes is not whole rows of {m.row_stride}")
    if m.frame_id != "lidar":
        fail(f"{path}: {topic}: frame {m.frame_id!r}, expected 'lidar'")
    if colours and not {"red", "green", "blue", "alpha"} <= set(names):
        fail(f"{path}: {topic}: fields {names} lack red, green, blue, alpha")
    for f in m.fields:
        if f.offset >= m.cell_stride:
            fail(f"{path}: {topic}: field {f.name} at byte {f.offset} of a {m.cell_stride}-byte cell")


def check_file(path, expected):
    messages = read(path)
    count = Counter(topic for topic, _, _, _ in messages)
    for topic, schema in expected.items():
        if count[topic] == 0:
            fail(f"{path}: no {topic} messages (topics: {sorted(count)})")
    for topic, schema, _, m in messages:
        if topic in expected and expected[topic] and schema != expected[topic]:
            fail(f"{path}: {topic} has schema {schema}, expected {expected[topic]}")
        if schema == "foxglove.RawImage":
            check_image(path, topic, m)
        if schema == "foxglove.Grid":
            check_grid(path, topic, m, colours=True)
    return messages, count


def main():
    if len(sys.argv) not in (2, 3):
        fail(__doc__)
    run = Path(sys.argv[1])
    layout = Path(sys.argv[2]) if len(sys.argv) == 3 else Path(__file__).parents[2] / "docs/foxglove-layout.json"
    results = sorted((run / "results").glob("*.mcap"))
    if not results:
        fail(f"{run}/results: no results MCAP")
    topics = set()
    for res in results:
        recording = run / "sequences" / res.name
        rec_messages, rec_count = check_file(recording, RECORDING_TOPICS)
        res_messages, res_count = check_file(res, {t: "foxglove.Grid" for t in RESULTS_TOPICS})
        predictions = [t for t in res_count if t.startswith("/bev/prediction/")]
        if not predictions:
            fail(f"{res}: no /bev/prediction/METHOD topic")
        frames = {t for topic, _, t, _ in rec_messages if topic == "/lidar/points"}
        stray = {t for _, _, t, _ in res_messages} - frames
        if stray:
            fail(f"{res}: {len(stray)} log times that are no frame of {recording}")
        n = res_count["/bev/pseudo_label"]
        for t in RESULTS_TOPICS + predictions:
            if res_count[t] != n:
                fail(f"{res}: {res_count[t]} {t} messages for {n} frames")
        topics |= set(rec_count) | set(res_count)
        print(
            f"{recording.name}: {sum(rec_count.values())} messages on {len(rec_count)} topics; "
            f"{res.name} (results): {n} frames x {len(res_count)} grids ({', '.join(sorted(res_count))}); all decode"
        )
    config = json.loads(layout.read_text())
    named = set()
    for panel in config["configById"].values():
        named |= set(panel.get("topics", {}))
        image = panel.get("imageMode", {})
        named |= {image[k] for k in ("imageTopic", "calibrationTopic") if k in image}
    missing = named - topics
    if missing:
        fail(f"{layout}: topics {sorted(missing)} are in no file of {run}")
    print(f"{layout.name}: all {len(named)} topics it shows are in the files")


if __name__ == "__main__":
    main()
