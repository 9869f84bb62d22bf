"""Three independent decoders of a bag (rosbags, mcap-ros2-support, rclpy) to plain values."""

from __future__ import annotations

import array
import dataclasses
import importlib
import json
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader

import msg_adapters as ma
from water_tank_sim.bags.writer import load_metadata

TS = ma.rosbags_types().typestore


def canon(value):
    """A decoder-independent plain value (dicts, lists, numbers, bytes, strings)."""
    if isinstance(value, np.ndarray):
        value = value.tobytes() if value.dtype == np.uint8 else value.tolist()
    if isinstance(value, array.array):
        value = value.tobytes() if value.typecode == 'B' else value.tolist()
    if isinstance(value, (bytes, bytearray)):
        return value[0] if len(value) == 1 else bytes(value)  # `byte` fields: int or bytes
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, (list, tuple)):
        return [canon(v) for v in value]
    if hasattr(value, 'get_fields_and_field_types'):  # rclpy
        names = list(value.get_fields_and_field_types())
    elif dataclasses.is_dataclass(value):  # rosbags
        names = [f.name for f in dataclasses.fields(value)  # constants have defaults
                 if f.default is dataclasses.MISSING]
    else:  # mcap_ros2 (SimpleNamespace subclasses)
        names = list(type(value).__slots__)
    return {n: canon(getattr(value, n)) for n in names}


def tie_key(m: tuple) -> tuple:
    """Sort key of a decoded message when decoders order same-time messages differently."""
    return (m[1], m[0], json.dumps(m[2], default=repr, sort_keys=True))


def rclpy_class(msgtype: str):
    """The rclpy class of a type name."""
    pkg, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def decode_rosbags(path: Path) -> list[tuple[str, int, dict]]:
    """(topic, bag time, value) of every message, by rosbags."""
    with Reader(path) as r:
        return [(c.topic, t, canon(TS.deserialize_cdr(d, c.msgtype))) for c, t, d in
                r.messages()]


def decode_rclpy(path: Path) -> list[tuple[str, int, dict]]:
    """(topic, bag time, value) of every message, by rclpy.serialization."""
    from rclpy.serialization import deserialize_message
    with Reader(path) as r:
        return [(c.topic, t, canon(deserialize_message(bytes(d), rclpy_class(c.msgtype))))
                for c, t, d in r.messages()]


def decode_mcap(path: Path) -> list[tuple[str, int, dict]]:
    """(topic, log time, value) of every message, by mcap + mcap-ros2-support (MCAP only)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = []
    for rel in load_metadata(path / 'metadata.yaml')['relative_file_paths']:
        with (path / rel).open('rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            out.extend((ch.topic, m.log_time, canon(d)) for _, ch, m, d in
                       reader.iter_decoded_messages(log_time_order=True))
    return out
