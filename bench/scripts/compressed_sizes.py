"""The size a recording would have compressed: every message of FILE.mcap re-chunked (64 KiB
chunks, as `supervisor run --record` writes them) with zstd and with lz4 by Python's `mcap`
writer, beside the file's own (uncompressed) size.

    target/ci-venv/bin/python bench/scripts/compressed_sizes.py FILE.mcap TICKS
"""

import os
import sys
import tempfile

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer


def rechunk(src, dst, compression):
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        writer = Writer(out, compression=compression, chunk_size=64 * 1024)
        writer.start()
        schemas = {k: writer.register_schema(s.name, s.encoding, s.data) for k, s in summary.schemas.items()}
        channels = {
            k: writer.register_channel(c.topic, c.message_encoding, schemas[c.schema_id])
            for k, c in summary.channels.items()
        }
        for _, channel, m in reader.iter_messages(log_time_order=False):
            writer.add_message(channels[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
        writer.finish()


def main():
    path, ticks = sys.argv[1], int(sys.argv[2])
    size = os.path.getsize(path)
    print(f"uncompressed: {size} B, {size / ticks:.0f} B/tick")
    for compression in (CompressionType.ZSTD, CompressionType.LZ4):
        with tempfile.TemporaryDirectory() as d:
            dst = os.path.join(d, "out.mcap")
            rechunk(path, dst, compression)
            small = os.path.getsize(dst)
        print(f"{compression.name.lower()}: {small} B, {small / ticks:.0f} B/tick, {size / small:.2f}x smaller")


if __name__ == "__main__":
    main()
