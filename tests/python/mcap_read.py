"""Reads an MCAP file with the Python `mcap` package (what Foxglove's own tools use).

Prints one JSON object: per topic its schema (name, encoding, the JSON Schema's
top-level fields), message encoding and message count, the first message of each
topic (decoded JSON), the metadata records' names, and whether the summary was found.
"""

import json
import sys

from mcap.reader import make_reader


def main():
    path = sys.argv[1]
    out = {"topics": {}, "metadata": []}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        out["has_summary"] = summary is not None
        for schema, channel, message in reader.iter_messages():
            t = out["topics"].setdefault(channel.topic, {
                "schema_name": schema.name if schema else None,
                "schema_encoding": schema.encoding if schema else None,
                "schema_fields": sorted(json.loads(schema.data)["properties"]) if schema else [],
                "message_encoding": channel.message_encoding,
                "count": 0,
                "first": json.loads(message.data),
            })
            t["count"] += 1
        out["metadata"] = [m.name for m in reader.iter_metadata()]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
