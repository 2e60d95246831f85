"""Reads an MCAP file with the official `mcap` reader and decodes every message independently of
cfmmr's own code: CDR with the official ROS 2 decoder (`mcap-ros2-support`), protobuf (the 3D
scene) with the official protobuf decoder (`mcap-protobuf-support`), JSON with Python's `json`.
Prints one JSON object: per topic the message count, the first and last step (or cycle),
a few decoded fields, the events, and the final histogram snapshot."""
import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory

out = {"topics": {}, "metadata": {}, "schemas": {}, "events": [], "snapshots": 0, "final_snapshot": None}
cdr = DecoderFactory()
protobuf = ProtobufDecoderFactory()
decoders = {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    out["summary_channels"] = len(summary.channels) if summary else 0
    for schema, channel, message in reader.iter_messages():
        if channel.message_encoding == "json":
            assert schema.encoding == "jsonschema", schema
            decoded = json.loads(message.data)
        else:
            if channel.id not in decoders:
                factory = protobuf if channel.message_encoding == "protobuf" else cdr
                decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            decoded = decoders[channel.id](message.data)
        t = out["topics"].setdefault(channel.topic, {"count": 0, "first": None, "last": None})
        t["count"] += 1
        out["schemas"][channel.topic] = schema.name
        if channel.topic == "events":
            out["events"].append({"kind": decoded["kind"], "node": decoded["node"], "detail": decoded["detail"]})
            continue
        if channel.topic == "summary":
            out["summary"] = decoded
            continue
        if channel.topic == "telemetry/histograms":
            out["snapshots"] += 1
            if decoded["final"]:
                out["final_snapshot"] = decoded
            continue
        if channel.topic == "scene":
            if t["count"] == 1:
                robot = [e for e in decoded.entities if e.id == "robot"][0]
                out["scene_first"] = {
                    "entities": [e.id for e in decoded.entities],
                    "frame_id": robot.frame_id,
                    "cubes": len(robot.cubes),
                    "axle0": [robot.cubes[0].pose.position.x, robot.cubes[0].pose.position.y],
                }
            continue
        if channel.topic.startswith("timing/"):
            seq = decoded.cycle
        else:
            seq = getattr(decoded, "step", None)
        if t["first"] is None:
            t["first"] = seq
        t["last"] = seq
        if channel.topic == "truth" and t["count"] == 1:
            out["truth_first"] = {"n_axles": decoded.n_axles, "axle0_pose": list(decoded.axles[0].pose), "centre": list(decoded.centre)}
        if channel.topic == "timing/plant":
            out["timing_plant_last"] = {"step": decoded.step, "sim_time_s": decoded.sim_time_s}
        if channel.topic == "truth":
            out.setdefault("truth_log_time", [message.log_time, message.log_time])[1] = message.log_time
        if channel.topic == "torque/0":
            out["torque0_last"] = {"step": decoded.step, "left_nm": decoded.left_nm, "right_nm": decoded.right_nm}
    for m in reader.iter_metadata():
        out["metadata"][m.name] = sorted(m.metadata.keys())
print(json.dumps(out))
