"""The JSON Schemas of the telemetry records, one file per topic: the single definition (docs/telemetry.md).

`<topic>.json` here describes every record published on `quadsil/<sysid>/<topic>` (draft 2020-12, titled
`quadsil.<topic>`); `alive.json` the liveliness events a recording keeps. Recordings (MCAP) and the live
Foxglove bridge give each channel its topic's schema; tests validate every published sample against them.
A topic without a file (a future or foreign one) gets `generic_schema`: any JSON object.
"""

from __future__ import annotations

import copy
import json
from functools import cache
from importlib import resources
from typing import Any

TOPICS = ("state", "motors", "control", "status", "mission")  # the data topics that have a schema file
ALIVE = "alive"
ENCODING = "jsonschema"  # MCAP / Foxglove schema encoding of these files


def schema_name(topic: str) -> str:
    """The schema's name (its `title`) for a topic: `quadsil.<topic>` (sub-keys `a/b` as `a.b`)."""
    return "quadsil." + topic.replace("/", ".")


@cache
def _text(topic: str) -> str | None:
    if topic not in TOPICS and topic != ALIVE:
        return None
    return resources.files(__name__).joinpath(f"{topic}.json").read_text(encoding="utf-8")


def schema_bytes(topic: str) -> bytes:
    """The schema of `topic` as shipped (UTF-8 JSON), or the generic one for a topic without a file."""
    text = _text(topic)
    return (text if text is not None else json.dumps(generic_schema(topic))).encode("utf-8")


def schema(topic: str) -> dict[str, Any]:
    """The schema of `topic` as a dict (a fresh copy: callers may change it)."""
    return copy.deepcopy(_parsed(topic))


@cache
def _parsed(topic: str) -> dict[str, Any]:
    return json.loads(schema_bytes(topic))


def generic_schema(topic: str) -> dict[str, Any]:
    """What a topic without a schema file gets: any JSON object, named like the others."""
    return {"title": schema_name(topic), "type": "object", "description": f"records of {topic!r} (no schema file)"}
