"""Reads a .rrd with Rerun's own Python SDK (rerun-sdk, independent of the Rust writer) and prints,
as JSON, the recordings' application ids and, per entity path: the rows (samples) of temporal data,
whether it holds static data, its timelines, its components, and the values per row of its
temporal components (e.g. 27 for a joint series).

    python rerun_read.py FILE.rrd
"""
import json
import sys

import rerun as rr
from rerun.experimental import RrdReader


def main(path):
    reader = RrdReader(path)
    entities = {}
    # stream() reads files with or without a footer (the Rerun CLI's --save writes none).
    for chunk in reader.stream():
        e = entities.setdefault(chunk.entity_path, {
            "rows": 0, "static": False, "timelines": [], "components": [], "instances": None,
        })
        if chunk.is_static:
            e["static"] = True
        else:
            e["rows"] += chunk.num_rows
        for t in chunk.timeline_names:
            if t not in e["timelines"]:
                e["timelines"].append(t)
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" not in name:
                continue  # row ids and timelines
            if name not in e["components"]:
                e["components"].append(name)
            if not chunk.is_static and batch.num_rows and e["instances"] is None:
                first = batch.column(name)[0].as_py()
                e["instances"] = len(first) if isinstance(first, list) else 1
    print(json.dumps({
        "rerun_version": rr.__version__,
        "recordings": [str(r) for r in reader.recordings()],
        "entities": entities,
    }))


if __name__ == "__main__":
    main(sys.argv[1])
