"""Copies an MCAP file with the official `mcap` reader and writer, changing one byte: the byte at
OFFSET of the payload (after the 4-byte CDR header) of the message on TOPIC whose plant step (the
first 8 bytes) is STEP. Schemas, channels and metadata are copied as they are.

    python3 alter_mcap.py IN OUT TOPIC STEP OFFSET
"""
import struct
import sys

from mcap.reader import make_reader
from mcap.writer import Writer

src, dst, topic, step, offset = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
changed = 0
with open(src, "rb") as f, open(dst, "wb") as out:
    reader = make_reader(f)
    writer = Writer(out)
    writer.start(profile="cfmmr", library="alter_mcap.py")
    schemas, channels = {}, {}
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        if schema.id not in schemas:
            schemas[schema.id] = writer.register_schema(name=schema.name, encoding=schema.encoding, data=schema.data)
        if channel.id not in channels:
            channels[channel.id] = writer.register_channel(
                topic=channel.topic, message_encoding=channel.message_encoding,
                schema_id=schemas[schema.id], metadata=channel.metadata)
        data = message.data
        if channel.topic == topic and not changed and struct.unpack_from("<Q", data, 4)[0] == step:
            b = bytearray(data)
            b[4 + offset] ^= 0x01
            data = bytes(b)
            changed += 1
        writer.add_message(channel_id=channels[channel.id], log_time=message.log_time,
                           publish_time=message.publish_time, data=data, sequence=message.sequence)
    for m in reader.iter_metadata():
        writer.add_metadata(name=m.name, data=m.metadata)
    writer.finish()
print(changed)
