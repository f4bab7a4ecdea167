"""Reads MCAP files with the PyPI `mcap` package (an implementation
independent of the Rust crate that wrote them) and prints, as one JSON
object per file, what a reader sees: the profile and library, the schemas
and channels, the messages per topic, the time range, the metadata
records, and the first problem found, if any.

Checked per file: the summary's statistics agree with the messages read
(count per channel, start and end time), every message's schema is
`jsonschema` and its channel `json`, every message decodes as a JSON
object, each channel's sequence numbers count up from 0, and its log times
never go back.

Used by tools/tests/mcap_export.rs; run by hand as
`python3 tools/tests/python/mcap_check.py FILE.mcap...`.
"""

import json
import sys

from mcap.reader import make_reader


def check(path):
    problems = []
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        if summary is None:
            return {"file": path, "problem": "no summary section"}
        counts = {}
        last_time = {}
        next_seq = {}
        first = None
        last = None
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            if schema is None or schema.encoding != "jsonschema":
                problems.append(f"{topic}: schema encoding is not jsonschema")
            if channel.message_encoding != "json":
                problems.append(f"{topic}: message encoding {channel.message_encoding!r}")
            if not isinstance(json.loads(message.data), dict):
                problems.append(f"{topic}: a message is not a JSON object")
            if message.sequence != next_seq.get(topic, 0):
                problems.append(
                    f"{topic}: sequence {message.sequence}, expected {next_seq.get(topic, 0)}"
                )
            next_seq[topic] = message.sequence + 1
            if message.log_time < last_time.get(topic, 0):
                problems.append(f"{topic}: log time goes back at sequence {message.sequence}")
            last_time[topic] = message.log_time
            first = message.log_time if first is None else min(first, message.log_time)
            last = message.log_time if last is None else max(last, message.log_time)
        stats = summary.statistics
        by_channel = {summary.channels[c].topic: n for c, n in stats.channel_message_counts.items()}
        if by_channel != counts:
            problems.append(f"summary counts {by_channel} differ from the messages read {counts}")
        if stats.message_count != sum(counts.values()):
            problems.append("summary message_count differs from the messages read")
        if counts and (stats.message_start_time, stats.message_end_time) != (first, last):
            problems.append("summary time range differs from the messages read")
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        return {
            "file": path,
            "profile": header.profile,
            "library": header.library,
            "schemas": sorted({s.name for s in summary.schemas.values()}),
            "topics": counts,
            "start_ns": first,
            "end_ns": last,
            "chunks": len(summary.chunk_indexes),
            "compression": sorted({c.compression for c in summary.chunk_indexes}),
            "metadata": metadata,
            "problem": problems[0] if problems else None,
        }


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(json.dumps(check(p)))
