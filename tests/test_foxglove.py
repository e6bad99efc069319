"""Foxglove's conventions in the logs' schemas: /hil/events is foxglove.Log as Foxglove defines it, levels follow
the event, and every field description says what the field is (the truth log's too)."""

from __future__ import annotations

import json

from hil.log.columns import columns_schema
from hil.log.schemas import EVENT_LEVEL, EVENT_SCHEMA, FRAME_SCHEMA, EventKind, LogLevel, cycle_fields, cycle_schema
from hil.log.truth import DESCRIPTIONS, FIELDS, SCHEMA

# foxglove.Log's fields as Foxglove publishes them (foxglove-sdk schemas/jsonschema/Log.json)
FOXGLOVE_LOG = {
    "timestamp": {"type": "object", "title": "time", "properties": {
        "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
        "description": "Timestamp of log message"},
    "level": {"title": "foxglove.LogLevel", "description": "Log level", "oneOf": [
        {"title": "UNKNOWN", "const": 0, "description": "Unknown log level"},
        {"title": "DEBUG", "const": 1, "description": "Debug log level"},
        {"title": "INFO", "const": 2, "description": "Info log level"},
        {"title": "WARNING", "const": 3, "description": "Warning log level"},
        {"title": "ERROR", "const": 4, "description": "Error log level"},
        {"title": "FATAL", "const": 5, "description": "Fatal log level"}]},
    "message": {"type": "string", "description": "Log message"},
    "name": {"type": "string", "description": "Process or node name"},
    "file": {"type": "string", "description": "Filename"},
    "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
}


def test_events_are_foxglove_log() -> None:
    doc = json.loads(EVENT_SCHEMA)
    assert doc["title"] == "foxglove.Log"
    assert {k: doc["properties"][k] for k in FOXGLOVE_LOG} == FOXGLOVE_LOG
    assert doc["required"] == list(FOXGLOVE_LOG)
    assert set(doc["properties"]) - set(FOXGLOVE_LOG) == {"kind", "t_ns"}  # ours, which the Log panel ignores


def test_levels_follow_the_event() -> None:
    assert set(EVENT_LEVEL) == set(EventKind)
    want = {LogLevel.INFO: {"START", "STOP", "STATE", "INFO", "SUMMARY"},
            LogLevel.WARNING: {"OVERRUN", "HELD_OVER", "DROPPED", "WARNING"}, LogLevel.ERROR: {"FAULT", "SAFE_STOP"}}
    assert {lv: {k.name for k, v in EVENT_LEVEL.items() if v is lv} for lv in want} == want


def test_descriptions_say_what_each_field_is() -> None:
    fields = cycle_fields(("proposed", "rigid"))
    props = json.loads(cycle_schema(fields, ("proposed", "rigid")))["properties"]
    assert props["proposed_err"]["description"].startswith("observer proposed: estimate - load encoder")
    assert props["rigid_omega_l"]["description"] == "observer rigid: estimated link speed [rad/s]"
    assert "monotonic" in props["t_ns"]["description"] and "Unix epoch" in props["t_ns"]["description"]
    frame = json.loads(FRAME_SCHEMA)["properties"]
    assert frame["data"]["type"] == "array" and {"is_rx", "is_extended", "is_error", "dlc"} <= set(frame)
    # the truth log: true plant state and plant time, not observer estimates nor the monotonic clock
    truth_cols = json.loads(columns_schema(FIELDS, DESCRIPTIONS, "plant_truth_columns", "/plant/truth"))["properties"]
    for f in ("t_ns", *FIELDS):
        text = truth_cols[f]["description"]
        assert "observer" not in text and "monotonic" not in text and text.startswith(DESCRIPTIONS[f]), f
    assert all(SCHEMA["properties"][f]["description"] == DESCRIPTIONS[f] for f in FIELDS)


def test_columns_title_says_it_is_for_replay() -> None:
    title = json.loads(columns_schema(cycle_fields(("proposed",))))["title"]
    assert title.startswith("hil.CycleColumns: /hil/cycle again") and "for hil replay (plot /hil/cycle)" in title
