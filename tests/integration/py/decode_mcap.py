"""Reads an MCAP file with the official `mcap` reader and decodes every message with the official
ROS 2 CDR decoder (`mcap-ros2-support`), independently of cfmmr's own code. Prints one JSON object:
per topic the message count, the first and last step (or cycle), and a few decoded fields."""
import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

out = {"topics": {}, "metadata": {}, "schemas": {}}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    summary = reader.get_summary()
    out["summary_channels"] = len(summary.channels) if summary else 0
    for schema, channel, message, decoded in reader.iter_decoded_messages():
        t = out["topics"].setdefault(channel.topic, {"count": 0, "first": None, "last": None})
        t["count"] += 1
        seq = getattr(decoded, "step", None) if not channel.topic.startswith("timing/") else decoded.cycle
        if t["first"] is None:
            t["first"] = seq
        t["last"] = seq
        out["schemas"][channel.topic] = schema.name
        if channel.topic == "truth" and t["count"] == 1:
            out["truth_first"] = {"n_axles": decoded.n_axles, "axle0_pose": list(decoded.axles[0].pose), "centre": list(decoded.centre)}
        if channel.topic == "torque/0":
            out["torque0_last"] = {"step": decoded.step, "left_nm": decoded.left_nm, "right_nm": decoded.right_nm}
    for m in reader.iter_metadata():
        out["metadata"][m.name] = sorted(m.metadata.keys())
print(json.dumps(out))
