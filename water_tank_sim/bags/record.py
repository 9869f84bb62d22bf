"""Recording a run: the node's recorder and the headless one write the same kind of bag."""

# A bag holds every output the node publishes, every input as it took effect (raw messages on
# their own topics), an ordered events log (`~/events`, std_msgs/String JSON) saying which
# input took effect before which step, and the complete configuration (`~/config`, first
# message, and metadata.yaml custom_data). Bag time is the run's sim time: the sum of dt over
# every step so far, monotonic across resets and rate changes. An input is stamped with the
# time at which it took effect (before the step that consumed it), an output with the end of
# the step that produced it. Serialisation and disk writes run on a background thread.

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msg_adapters as ma

from ..config import Config
from ..node_params import NODE_SPECS, parse_cloud_fields
from ..publish import Status, TickPublisher
from .layout import (CONFIG, CUSTOM_DATA_KEY, EVENTS, FORMAT, INPUT_KINDS, NODE_NAME, TOPICS,
                     qualify)
from .writer import BackgroundWriter, SplitWriter, WriterTopic

# Outputs a recorder asks the node to build even when nobody subscribes. particles/markers is
# left out: it repeats the cloud and is the costliest message to build (it is still recorded
# while someone subscribes, since the node then publishes it).
WANTED_OUTPUTS = frozenset({'particles', 'tank/pose', 'diagnostics', 'tank/markers', '/clock',
                            'tank/wrench', 'tank/gauges'})
# A headless run has no wall clock to fall behind, nor inputs to refuse: its status is fixed.
HEADLESS_STATUS = Status('ok', 'running (headless)')


class RunClock:
    """Bag time of a run [ns]: sim time summed over every step, monotonic across resets."""

    def __init__(self, rate_hz: float) -> None:
        self.steps = 0
        self._rate = float(rate_hz)
        self._base_ns = 0
        self._base_step = 0

    def now_ns(self) -> int:
        """Bag time after `steps` steps."""
        return self._base_ns + round((self.steps - self._base_step) * 1e9 / self._rate)

    def step(self) -> None:
        """One more step done."""
        self.steps += 1

    def set_rate(self, rate_hz: float) -> None:
        """Steps from now on last 1 / rate_hz."""
        if float(rate_hz) != self._rate:
            self._base_ns = self.now_ns()
            self._base_step = self.steps
            self._rate = float(rate_hz)


def default_node_options(**overrides: Any) -> dict[str, Any]:
    """The node's options (NODE_SPECS) at their defaults, with overrides."""
    opts = {s.name: s.default for s in NODE_SPECS}
    opts.update(overrides)
    return opts


def serialize_any(msg: Any) -> bytes:
    """CDR bytes of an rclpy or a rosbags message."""
    msgtype = getattr(type(msg), '__msgtype__', None)
    if isinstance(msgtype, str):
        return bytes(ma.rosbags_types().typestore.serialize_cdr(msg, msgtype))
    from rclpy.serialization import serialize_message
    return serialize_message(msg)


def _size_hint(msg: Any) -> int:
    if isinstance(msg, bytes):  # already serialised (the node sent it to Foxglove)
        return len(msg)
    data = getattr(msg, 'data', None)
    try:
        return len(data) + 64 if data is not None else 256
    except TypeError:
        return 256


def _string_cdr(text: str) -> bytes:
    types = ma.rosbags_types()
    cls = types.typestore.types['std_msgs/msg/String']
    return bytes(types.typestore.serialize_cdr(cls(data=text), 'std_msgs/msg/String'))


def _dumps(obj: Any) -> str:
    return json.dumps(obj, separators=(',', ':'), sort_keys=False)


@dataclass(frozen=True)
class BagFormat:
    """How the bag is written: storage 'mcap' or 'sqlite3', rosbag2 version 8 or 9,
    split_size bytes per file and split_duration bag seconds per file (0: no limit)."""

    storage: str = 'mcap'
    version: int = 9
    split_size: int = 0
    split_duration: float = 0.0


@dataclass(frozen=True)
class WriteQueue:
    """How messages reach the file: serialize (message -> CDR bytes, on the writer thread),
    threaded (write on a background thread; False: in the caller, for measurements), block
    (wait for room in a full queue instead of dropping outputs), max_bytes (queue bound)."""

    serialize: Callable[[Any], bytes] = serialize_any
    threaded: bool = True
    block: bool = False
    max_bytes: int = 256 * 2**20


class Recording:
    """The recorder core shared by NodeRecorder and HeadlessRecorder.

    Attributes:
        clock: bag time and the run's step count.
        topics: topic key (layout.TOPICS) -> fully qualified name in the bag.
        payload: the configuration record (also in custom_data and on `~/config`).
    """

    def __init__(self, path: str | Path, *, cfg: Config, node_options: dict[str, Any],
                 source: str, namespace: str = '/', node_name: str = NODE_NAME,
                 topic_names: dict[str, str] | None = None, fmt: BagFormat = BagFormat(),
                 queue: WriteQueue = WriteQueue()) -> None:
        """Open the bag and write the configuration.

        Args:
            path: the bag directory (must not exist).
            cfg: the effective configuration at the start.
            node_options: the node's options (frame, colours, cloud fields, recording).
            source: 'node' or 'headless'.
            namespace: the node namespace (topic names are qualified with it).
            node_name: the node name (for the private `~/events` and `~/config`).
            topic_names: names as the node resolved them (remapping), by layout key.
            fmt: storage, version and splitting (BagFormat).
            queue: serialisation and the writer queue (WriteQueue).

        Raises:
            RecordError: the bag cannot be created (see SplitWriter.open).
        """
        names = {t.key: qualify(t.key, namespace, node_name) for t in TOPICS}
        names.update(topic_names or {})
        self.topics = names
        self.clock = RunClock(cfg.rate_hz)
        self.payload = {
            'format': FORMAT, 'source': source, 'namespace': namespace, 'node': node_name,
            'scene': cfg.scene, 'seed': cfg.seed, 'rate_hz': cfg.rate_hz,
            'config': cfg.as_dict(), 'node_options': dict(node_options), 'topics': names,
            'created': time.strftime('%Y-%m-%dT%H:%M:%S%z'),
        }
        text = _dumps(self.payload)
        writer = SplitWriter(
            path, [WriterTopic(names[t.key], t.msgtype, (t.qos.to_rosbags(),)) for t in TOPICS],
            storage=fmt.storage, version=fmt.version, split_size=fmt.split_size,
            split_duration_ns=round(fmt.split_duration * 1e9),
            custom_data={CUSTOM_DATA_KEY: text})
        self.path = writer.path
        self.bg = BackgroundWriter(writer, queue.serialize, threaded=queue.threaded,
                                   block=queue.block, max_bytes=queue.max_bytes)
        self.seq = 0
        self.counts = {key: 0 for key in INPUT_KINDS}
        self.node_options = dict(node_options)
        self._fresh_step = True
        self._step_without_cloud = False  # the last step's cloud not recorded yet
        self.closed = False
        self.bg.put(names[CONFIG.key], 0, _string_cdr(text), critical=True)

    @property
    def active(self) -> bool:
        """Still recording (not closed, no write error)."""
        return not self.closed and self.bg.error is None

    def event(self, kind: str, **fields: Any) -> None:
        """Append one entry to the events log at the current step."""
        ev = {'seq': self.seq, 'step': self.clock.steps, 't': self.clock.now_ns(),
              'kind': kind, **fields}
        self.seq += 1
        self.bg.put(self.topics[EVENTS.key], ev['t'], _string_cdr(_dumps(ev)), critical=True)

    def input(self, key: str, msg: Any) -> None:
        """An input message took effect now (before the next step)."""
        index = self.counts[key]
        self.counts[key] = index + 1
        self.event(INPUT_KINDS[key], topic=self.topics[key], index=index)
        self.bg.put(self.topics[key], self.clock.now_ns(), msg, _size_hint(msg), critical=True)

    def record_input(self, key: str, msg: Any) -> None:
        """An input or a request took effect now (before the next step): an input message
        (layout.INPUT_KINDS) goes to its own topic with an event; `pause` (msg: the new
        state) and the other requests (reset, step, spawn_block) are events only."""
        if key in INPUT_KINDS:
            self.input(key, msg)
        elif key == 'pause':
            self.event('pause', paused=bool(msg))
        else:
            self.event(key)

    def options(self, node_options: dict[str, Any]) -> None:
        """Log node options (cloud fields, colours, frame) when they changed."""
        if node_options != self.node_options:
            self.node_options = dict(node_options)
            self.event('options', node=self.node_options)

    def config(self, cfg: Config, live: bool) -> None:
        """A new effective configuration took effect (live: set_live, else reset)."""
        self.event('config', live=bool(live), config=cfg.as_dict())
        self.clock.set_rate(cfg.rate_hz)

    def after_step(self) -> None:
        """One sim.step() was done."""
        self.clock.step()
        self._fresh_step = True
        self._step_without_cloud = True

    def output(self, key: str, msg: Any) -> bool:
        """An output message at the current bag time; False if it was dropped."""
        topic = self.topics.get(key)
        if topic is None:  # not in layout.OUTPUTS: not part of the recording
            return False
        if key == 'particles':
            if not self._fresh_step:
                self.event('publish')  # published without a step (paused, after inputs)
            self._fresh_step = False
            self._step_without_cloud = False
        return self.bg.put(topic, self.clock.now_ns(), msg, _size_hint(msg))

    def stats(self) -> dict[str, Any]:
        """Counters for diagnostics."""
        bg = self.bg
        st = bg.writer.stats
        # messages: what reached the file (flushed or in a completed file), what a crash
        # keeps; buffered: written to the storage writer, not yet flushed.
        return {'recording': self.active, 'path': str(self.path), 'messages': st.flushed,
                'buffered': st.messages - st.flushed,
                'bytes': st.bytes, 'files': len(st.files), 'queued': bg.queued,
                'queued_max': bg.queued_max, 'dropped': bg.dropped,
                'dropped_after_error': bg.dropped_after_error, 'error': bg.error or '',
                'write_s': round(bg.write_time, 6), 'steps': self.clock.steps}

    def close(self) -> None:
        """Log the end, write what is queued and complete the bag."""
        if self.closed:
            return
        if self.bg.error is None:
            # cut: the stop came between the last step and its cloud (Ctrl-C mid-tick), so
            # that step has no output moment; resim then does not look for one
            self.event('end', dropped=self.bg.dropped, cut=self._step_without_cloud)
        self.closed = True
        self.bg.close()


class _Recorder:
    """What both recorders share: their Recording and its counters."""

    _rec: Recording

    @property
    def recording(self) -> Recording:
        """The recorder core."""
        return self._rec

    def stats(self) -> dict[str, Any]:
        """Counters for diagnostics (messages, bytes, files, queued, dropped, error)."""
        return self._rec.stats()


class NodeRecorder(_Recorder):
    """Records the rclpy node (see node.py: the recorder hooks)."""

    def __init__(self, node: Any, path: str) -> None:
        """Open the bag named by the node's `record` parameter.

        Args:
            node: the WaterTankNode (its cfg, node_opts and names are read).
            path: the bag directory.

        Raises:
            RecordError: the bag cannot be created.
        """
        opts = node.node_opts
        names = {t.key: node.resolve_topic_name(t.key) for t in TOPICS}
        self.node = node
        self._rec = Recording(
            path, cfg=node.cfg, node_options=opts, source='node',
            namespace=node.get_namespace(), node_name=node.get_name(), topic_names=names,
            fmt=BagFormat(opts['record_storage'], int(opts['record_version']),
                          int(opts['record_split_size']), float(opts['record_split_duration'])))
        self._dropped_seen = 0
        self._dropped_told = -1e9
        self._error_told = False
        node.get_logger().info(f'record: recording to {self._rec.path} '
                               f'({opts["record_storage"]}, version {opts["record_version"]})')

    def wants(self, topic: str) -> bool:
        """Should the node build this output for the recording?"""
        return topic in WANTED_OUTPUTS and self._rec.active

    def record_input(self, topic: str, msg: Any, sim: Any) -> None:
        """An input or service request took effect (called from the node's queue)."""
        if self._rec.active:
            self._rec.record_input(topic, msg)

    def record_config(self, cfg: Config, live: bool, sim: Any) -> None:
        """New parameters took effect (live: sim.set_live, else sim.reset)."""
        if self._rec.active:
            self._rec.config(cfg, live)

    def after_step(self, sim: Any) -> None:
        """Called right after each sim.step()."""
        rec = self._rec
        if rec.active:
            rec.options(self.node.node_opts)  # applied before this step
            if getattr(self.node, 'paused', False):
                rec.event('step')  # the `step` service: one step while paused
        rec.after_step()
        self._check()

    def record_output(self, topic: str, msg: Any, sim: Any) -> None:
        """The node published `msg` on `topic` (a key of layout.OUTPUTS)."""
        rec = self._rec
        if not rec.active:
            return
        if topic == 'particles':
            rec.options(self.node.node_opts)
        rec.output(topic, msg)

    def _logger(self) -> Any:
        """The node's logger; after shutdown (Ctrl-C) one that does not publish to /rosout."""
        import rclpy
        import rclpy.logging
        if rclpy.ok(context=self.node.context):
            return self.node.get_logger()
        return rclpy.logging.get_logger(f'{self.node.get_name()}.record')

    def _check(self) -> None:
        bg = self._rec.bg
        if bg.error is not None and not self._error_told:
            self._error_told = True
            self._logger().warning(f'record: {bg.error}; simulating on')
        now = time.monotonic()
        if bg.dropped > self._dropped_seen and now - self._dropped_told >= 5.0:
            self._dropped_seen = bg.dropped
            self._dropped_told = now
            self._logger().warning(f'record: the writer is behind (disk too slow?); '
                                   f'{bg.dropped} output messages dropped so far')

    def close(self) -> None:
        """Complete the bag (Ctrl-C, SIGTERM, node shutdown)."""
        self._rec.close()
        self._check()
        st = self._rec.stats()
        self._logger().info(
            f'record: closed {self._rec.path}: {st["messages"]} messages in {st["files"]} '
            f'file(s), {st["dropped"]} dropped')


class HeadlessRecorder(_Recorder):
    """Records `water-tank run --bag`: what the node would publish, without DDS."""

    def __init__(self, sim: Any, path: str | Path, *, storage: str = 'mcap', version: int = 9,
                 split_size: int = 0, split_duration: float = 0.0,
                 node_options: dict[str, Any] | None = None, threaded: bool = True,
                 log: Callable[[str], None] | None = None) -> None:
        """Open the bag.

        Args:
            sim: the simulator (stepped by the caller; call after_tick after each step).
            path: the bag directory (must not exist).
            storage: 'mcap' or 'sqlite3'.
            version: rosbag2 version 8 or 9.
            split_size: bytes per file (0: no split).
            split_duration: bag seconds per file (0: no split).
            node_options: node options (frame, colours, cloud fields); default the node's.
            threaded: serialise and write on a background thread.
            log: where warnings go (default stderr).

        Raises:
            RecordError: the bag cannot be created.
        """
        self.sim = sim
        self.types = ma.rosbags_types()
        opts = default_node_options(record=str(path), record_storage=storage,
                                    record_version=version, record_split_size=split_size,
                                    record_split_duration=split_duration)
        opts.update(node_options or {})
        self.opts = opts
        self.fields = parse_cloud_fields(opts['cloud_fields'])
        self._log = log or (lambda text: print(f'water-tank: {text}', file=sys.stderr))
        self._rec = Recording(path, cfg=sim.cfg, node_options=opts, source='headless',
                              fmt=BagFormat(storage, version, split_size, split_duration),
                              queue=WriteQueue(threaded=threaded, block=True))
        self.publisher = TickPublisher(self.types, 'water-tank run')
        sim.measure_wrench = True  # the recording holds tank/wrench
        self._next_status = float(opts['status_period'])
        self._error_told = False

    def set_options(self, node_options: dict[str, Any]) -> None:
        """Change node options (logged as an `options` event); an option that
        `node_options` lacks (a bag recorded before it existed) keeps its value."""
        self.opts = {**self.opts, **node_options}
        self.fields = parse_cloud_fields(self.opts['cloud_fields'])
        self._rec.options(self.opts)

    def record_input(self, key: str, msg: Any) -> None:
        """An input took effect (resim --out replays recorded inputs through this)."""
        self._rec.record_input(key, msg)

    def record_config(self, cfg: Config, live: bool) -> None:
        """A new configuration took effect."""
        self._rec.config(cfg, live)

    def wants(self, key: str) -> bool:
        """publish.Sink: the outputs a recording holds (WANTED_OUTPUTS)."""
        return key in WANTED_OUTPUTS

    def send(self, key: str, msg: Any) -> None:
        """publish.Sink: write one output at the current bag time."""
        self._rec.output(key, msg)

    def after_tick(self, stepped: bool = True) -> None:
        """Record the outputs of the tick just done (as the node publishes them)."""
        rec = self._rec
        if stepped:
            rec.after_step()
        if not rec.active:
            self._check()
            return
        sim, opts = self.sim, self.opts
        header = self.publisher.header(opts['frame_id'], ma.time_from_sec(self.types, sim.time))
        self.publisher.tick(sim, self, opts, self.fields, header, stepped)
        period = float(opts['status_period'])
        if period > 0 and sim.time >= self._next_status:
            self._next_status = sim.time + period
            self.publisher.diagnostics(sim, self, lambda: header,
                                       {'step_ms': 0.0, 'paused': False},
                                       lambda values: HEADLESS_STATUS)
        self._check()

    def _check(self) -> None:
        err = self._rec.bg.error
        if err is not None and not self._error_told:
            self._error_told = True
            self._log(f'record: {err}; simulating on')

    def close(self) -> None:
        """Complete the bag."""
        self._rec.close()
        self._check()


__all__ = ['WANTED_OUTPUTS', 'HeadlessRecorder', 'NodeRecorder', 'Recording', 'RunClock',
           'default_node_options', 'serialize_any']
