"""``carrier-appliance registers``: the effective PLC map for the PLC programmer."""

from __future__ import annotations

import argparse
import csv
import io
import json

from appliance.commands._plc_args import add_protocol_arguments, resolve

COLUMNS = ("block", "field", "location", "type", "encoding", "meaning")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_protocol_arguments(p)
    p.add_argument("--format", choices=("table", "csv", "json"), default="table", help="output format")


def run(args: argparse.Namespace) -> int:
    protocol, options = resolve(args)
    rows = protocol.register_map(options)
    heading = protocol.location_heading
    if args.format == "json":
        print(json.dumps({"plugin": protocol.name, "options": options.model_dump(mode="json"),
                          "location": heading, "fields": [r.as_dict() for r in rows]}, indent=2))
        return 0
    if args.format == "csv":
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow([heading if c == "location" else c for c in COLUMNS])
        for r in rows:
            writer.writerow([getattr(r, c) for c in COLUMNS])
        print(buf.getvalue(), end="")
        return 0
    summary = ", ".join(f"{k}={v}" for k, v in options.model_dump(mode="json").items())
    print(f"PLC map: plugin {protocol.name} ({summary})")
    table = [[heading if c == "location" else c for c in COLUMNS]] + [[getattr(r, c) for c in COLUMNS] for r in rows]
    widths = [max(len(line[i]) for line in table) for i in range(len(COLUMNS) - 1)]
    for n, line in enumerate(table):
        print("  ".join(v.ljust(w) for v, w in zip(line[:-1], widths)) + "  " + line[-1])
        if n == 0:
            print("  ".join("-" * w for w in widths) + "  " + "-" * 7)
    return 0
