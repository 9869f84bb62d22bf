"""Split-capable rosbag2 writer on rosbags, and a background thread that keeps it off the tick."""

# Layout, as `ros2 bag record` writes it: one bag directory `NAME/` with storage files
# `NAME_0.mcap`, `NAME_1.mcap`, ... and one `metadata.yaml` listing them. Each file is written
# by its own rosbags `Writer` into a scratch directory `NAME/NAME_i/` (rosbags names the file
# after its directory); when the file is complete it is moved up to `NAME/NAME_i.mcap` and
# `NAME/metadata.yaml` is rewritten atomically (temp + rename) to list every completed file.
# So after a crash (kill -9) the completed files are readable as they are, and the one in
# progress (flushed every `flush_period` seconds) is recovered by `water-tank bag repair`.

from __future__ import annotations

import collections
import errno
import os
import shutil
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from io import StringIO
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from ruamel.yaml import YAML

from .errors import RecordError

STORAGES = {'mcap': (StoragePlugin.MCAP, '.mcap'), 'sqlite3': (StoragePlugin.SQLITE3, '.db3')}
METADATA = 'metadata.yaml'
_RECORD_OVERHEAD = 31  # bytes an MCAP message record adds to the payload (opcode, length, times)


@dataclass(frozen=True)
class WriterTopic:
    """A topic of the bag: fully qualified name, type and offered QoS profiles."""

    name: str
    msgtype: str
    qos: tuple[Qos, ...] = ()


def _os_reason(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        return 'no space left on device'
    return exc.strerror or str(exc)


def load_metadata(path: Path) -> dict[str, Any]:
    """The `rosbag2_bagfile_information` mapping of a metadata.yaml."""
    data = YAML(typ='safe').load(path.read_text('utf8'))
    return data['rosbag2_bagfile_information']


def dump_metadata(bagdir: Path, info: dict[str, Any]) -> None:
    """Write `bagdir/metadata.yaml` atomically (a reader sees the old or the new file)."""
    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    stream = StringIO()
    yaml.dump({'rosbag2_bagfile_information': info}, stream)
    tmp = bagdir / (METADATA + '.tmp')
    tmp.write_text(stream.getvalue(), 'utf8')
    os.replace(tmp, bagdir / METADATA)


def merge_metadata(parts: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One bag's metadata from the metadata of its storage files (in file order).

    Args:
        parts: `rosbag2_bagfile_information` of each file as rosbags wrote it (one file each).

    Returns:
        The metadata listing every file, with summed topic counts and the overall time span.
    """
    out = dict(parts[0])
    files = [f for p in parts for f in p['files']]
    spans = [(f['starting_time']['nanoseconds_since_epoch'], f['duration']['nanoseconds'])
             for f in files if f['message_count']]
    start = min((s for s, _ in spans), default=0)
    end = max((s + d for s, d in spans), default=0)
    for f in files:  # rosbags gives an empty file the start time 2**63 - 1
        if not f['message_count']:
            f['starting_time'] = {'nanoseconds_since_epoch': start}
    topics: dict[tuple[str, str], dict[str, Any]] = {}
    for p in parts:
        for t in p['topics_with_message_count']:
            meta = t['topic_metadata']
            key = (meta['name'], meta['type'])
            if key in topics:
                topics[key]['message_count'] += t['message_count']
            else:
                topics[key] = {'topic_metadata': meta, 'message_count': t['message_count']}
    out.update({
        'relative_file_paths': [f['path'] for f in files],
        'files': files,
        'starting_time': {'nanoseconds_since_epoch': start},
        'duration': {'nanoseconds': end - start},
        'message_count': sum(f['message_count'] for f in files),
        'topics_with_message_count': list(topics.values()),
    })
    return out


def adopt_split(bagdir: Path, scratch: Path) -> dict[str, Any]:
    """Move a completed storage file from its scratch directory into the bag directory.

    Args:
        bagdir: the bag directory.
        scratch: `bagdir/NAME_i/`, holding the file and the metadata.yaml rosbags wrote.

    Returns:
        That file's metadata.
    """
    info = load_metadata(scratch / METADATA)
    for rel in info['relative_file_paths']:
        src = scratch / rel
        if src.exists():
            os.replace(src, bagdir / rel)
    (scratch / METADATA).unlink()
    shutil.rmtree(scratch, ignore_errors=True)
    return info


@dataclass
class _Split:
    index: int
    scratch: Path
    writer: Writer
    connections: dict[str, Any]
    count: int = 0
    bytes: int = 0
    start_ns: int = 0


@dataclass
class WriterStats:
    """What a SplitWriter wrote so far: ``messages`` handed to the storage writer, of which
    ``flushed`` reached the file (a flush or a completed file): what survives a crash."""

    messages: int = 0
    flushed: int = 0
    bytes: int = 0
    files: list[str] = field(default_factory=list)


class SplitWriter:
    """A rosbag2 bag of one or more storage files, split by size and/or duration.

    Not thread-safe: one thread writes (see BackgroundWriter).
    """

    def __init__(self, path: str | Path, topics: Sequence[WriterTopic], *, storage: str = 'mcap',
                 version: int = 9, split_size: int = 0, split_duration_ns: int = 0,
                 custom_data: dict[str, str] | None = None, typestore: Any = None) -> None:
        """Prepare (nothing is created before `open`).

        Args:
            path: the bag directory; must not exist.
            topics: every topic, registered in every file.
            storage: 'mcap' or 'sqlite3'.
            version: rosbag2 metadata version, 8 or 9.
            split_size: start a new file once one holds this many bytes (0: never).
            split_duration_ns: start a new file once one spans this much bag time (0: never).
            custom_data: metadata.yaml custom_data (strings).
            typestore: rosbags typestore for message definitions and hashes (default Jazzy).

        Raises:
            RecordError: unknown storage or version.
        """
        if storage not in STORAGES:
            msg = f'storage {storage!r} is not supported; use one of {", ".join(STORAGES)}'
            raise RecordError(msg)
        if version not in (8, 9):
            msg = f'bag version {version} is not supported; use 8 or 9'
            raise RecordError(msg)
        if typestore is None:
            import msg_adapters as ma
            typestore = ma.rosbags_types().typestore
        self.path = Path(path)
        self.name = self.path.name
        self.topics = list(topics)
        self.storage = storage
        self.version = version
        self.split_size = int(split_size)
        self.split_duration_ns = int(split_duration_ns)
        self.custom_data = dict(custom_data or {})
        # Message definition and type hash per type, once (every file registers every topic).
        self._defs = {t.msgtype: (typestore.generate_msgdef(t.msgtype, ros_version=2)[0],
                                  typestore.hash_rihs01(t.msgtype)) for t in self.topics}
        self.stats = WriterStats()
        self._parts: list[dict[str, Any]] = []
        self._split: _Split | None = None
        self.closed = False

    # ------------------------------------------------------------------ life cycle
    def open(self) -> None:
        """Create the bag directory and its first file.

        Raises:
            RecordError: the path exists, its directory cannot be created or written, or the
                disk is full.
        """
        if self.path.exists() or self.path.is_symlink():
            msg = f'{self.path} exists already, not overwriting.'
            raise RecordError(msg)
        try:
            self.path.mkdir(parents=True)
        except FileExistsError:
            msg = f'{self.path} exists already, not overwriting.'
            raise RecordError(msg) from None
        except OSError as exc:
            msg = f'cannot create bag directory {self.path}: {_os_reason(exc)}'
            raise RecordError(msg) from None
        try:
            self._open_split(0)
        except (OSError, WriterError) as exc:
            shutil.rmtree(self.path, ignore_errors=True)
            reason = _os_reason(exc) if isinstance(exc, OSError) else str(exc)
            msg = f'cannot write bag {self.path}: {reason}'
            raise RecordError(msg) from None

    def _open_split(self, index: int) -> None:
        scratch = self.path / f'{self.name}_{index}'
        writer = Writer(scratch, version=self.version, storage_plugin=STORAGES[self.storage][0])
        for k, v in self.custom_data.items():
            writer.set_custom_data(k, v)
        writer.open()
        try:
            conns = {t.name: writer.add_connection(
                t.name, t.msgtype, msgdef=self._defs[t.msgtype][0],
                rihs01=self._defs[t.msgtype][1], offered_qos_profiles=list(t.qos))
                for t in self.topics}
        except BaseException:
            writer.abort()
            raise
        self._split = _Split(index, scratch, writer, conns)

    def _close_split(self) -> None:
        split = self._split
        if split is None:
            return
        split.writer.close()  # on failure the split stays current, for abort()
        self._split = None
        self._parts.append(adopt_split(self.path, split.scratch))
        dump_metadata(self.path, merge_metadata(self._parts))
        self.stats.files.append(self._parts[-1]['relative_file_paths'][0])
        self.stats.flushed = self.stats.messages

    def write(self, topic: str, timestamp: int, data: bytes | memoryview) -> None:
        """Write one serialised message, starting a new file first if this one is full.

        Args:
            topic: fully qualified topic name (one of `topics`).
            timestamp: bag time [ns].
            data: CDR bytes.

        Raises:
            OSError: the disk is full or the file cannot be written.
            KeyError: an unknown topic.
        """
        split = self._split
        if split is None:
            msg = f'{self.path}: the bag is closed'
            raise RecordError(msg)
        size = len(data) + _RECORD_OVERHEAD
        if split.count and (
                (self.split_size and split.bytes + size > self.split_size)
                or (self.split_duration_ns
                    and timestamp - split.start_ns >= self.split_duration_ns)):
            self._close_split()
            self._open_split(split.index + 1)
            split = self._split
        if not split.count:
            split.start_ns = timestamp
        split.writer.write(split.connections[topic], timestamp, data)
        split.count += 1
        split.bytes += size
        self.stats.messages += 1
        self.stats.bytes += size

    def flush(self) -> None:
        """Push what is buffered to the file so a crash loses at most what came after.

        MCAP: the pending chunk is closed and written; sqlite3: the transaction is committed.
        (rosbags' storage writers have no public flush; this uses their documented attributes
        and does nothing if they change.)
        """
        split = self._split
        if split is None or not split.count:
            return
        storage = split.writer.storage
        chunk = getattr(storage, 'chunk', None)
        if chunk is not None and hasattr(storage, 'close_chunk'):
            if chunk.bio.tell():
                storage.close_chunk()
            storage.bio.flush()
        elif hasattr(storage, 'conn'):
            storage.conn.commit()
        else:
            return
        self.stats.flushed = self.stats.messages

    def close(self) -> None:
        """Complete the file in progress and write the final metadata.yaml."""
        if self.closed:
            return
        self.closed = True
        self._close_split()

    def abort(self) -> None:
        """Stop after an error: the file in progress is left for `bag repair`."""
        self.closed = True
        split, self._split = self._split, None
        if split is not None:
            try:
                split.writer.abort()
            except Exception:  # noqa: BLE001 - already failing; keep what is on disk
                pass


_STOP = object()


class BackgroundWriter:
    """Serialises and writes on a thread of its own behind a bounded queue.

    `put` never waits on the disk. When the queue is full a droppable message (an output) is
    dropped and counted; a critical one (events, inputs, configuration: what re-simulation
    needs) is always queued. With `block=True` (the headless recorder, which has no deadline)
    `put` waits for room instead of dropping.
    """

    def __init__(self, writer: SplitWriter, serialize: Callable[[Any], bytes], *,
                 max_items: int = 1024, max_bytes: int = 256 * 2**20,
                 flush_period: float = 1.0, threaded: bool = True, block: bool = False) -> None:
        """Open the bag on the writer thread (sqlite3 connections belong to one thread).

        Args:
            writer: a SplitWriter, not yet open (owned from now on).
            serialize: message -> CDR bytes (called on the writer thread).
            max_items: queue bound in messages.
            max_bytes: queue bound in (estimated) bytes.
            flush_period: seconds between flushes of the file in progress.
            threaded: False writes synchronously in `put` (for measurements).
            block: wait for room instead of dropping.

        Raises:
            RecordError: the bag cannot be created (raised here, in the caller's thread).
        """
        self.writer = writer
        self.serialize = serialize
        self.max_items = max_items
        self.max_bytes = max_bytes
        self.flush_period = flush_period
        self.block = block
        self.threaded = threaded
        self.error: str | None = None
        self.dropped = 0
        self.dropped_after_error = 0
        self.queued_max = 0
        self.write_time = 0.0
        self._queue: collections.deque[tuple[str, int, Any, int]] = collections.deque()
        self._pending_bytes = 0
        self._cond = threading.Condition()
        self._closing = False
        self._last_flush = time.monotonic()
        self._thread = None
        if not threaded:
            writer.open()
            return
        opened = threading.Event()
        failure: list[BaseException] = []

        def run() -> None:
            try:
                writer.open()
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                failure.append(exc)
                return
            finally:
                opened.set()
            self._run()
        self._thread = threading.Thread(target=run, name='bag-writer', daemon=True)
        self._thread.start()
        opened.wait()
        if failure:
            raise failure[0]

    # ------------------------------------------------------------------ producer side
    def put(self, topic: str, timestamp: int, payload: Any, size: int = 0,
            critical: bool = False) -> bool:
        """Queue one message.

        Args:
            topic: fully qualified topic name.
            timestamp: bag time [ns].
            payload: CDR bytes, or a message for `serialize`.
            size: estimated serialised size [bytes] (for the byte bound).
            critical: never dropped for lack of room.

        Returns:
            True if queued (or written), False if dropped (full queue, or stopped by an error).
        """
        if self.error is not None or self._closing:
            self.dropped_after_error += 1
            return False
        if not self.threaded:
            return self._write_one(topic, timestamp, payload)
        with self._cond:
            while not critical and self._full(size):
                if not self.block:
                    self.dropped += 1
                    return False
                self._cond.wait(0.5)
                if self.error is not None or not self._thread.is_alive():
                    self.dropped_after_error += 1
                    return False
            self._queue.append((topic, timestamp, payload, size))
            self._pending_bytes += size
            self.queued_max = max(self.queued_max, len(self._queue))
            self._cond.notify_all()
        return True

    def _full(self, size: int) -> bool:
        return bool(self._queue) and (len(self._queue) >= self.max_items
                                      or self._pending_bytes + size > self.max_bytes)

    @property
    def queued(self) -> int:
        """Messages waiting to be written."""
        return len(self._queue)

    # ------------------------------------------------------------------ writer side
    def _write_one(self, topic: str, timestamp: int, payload: Any) -> bool:
        t0 = time.perf_counter()
        try:
            data = payload if isinstance(payload, (bytes, bytearray, memoryview)) else (
                self.serialize(payload))
            self.writer.write(topic, timestamp, data)
            now = time.monotonic()
            if now - self._last_flush >= self.flush_period:
                self._last_flush = now
                self.writer.flush()
        except Exception as exc:  # noqa: BLE001 - any failure stops recording, not the sim
            self._fail(exc)
            return False
        finally:
            self.write_time += time.perf_counter() - t0
        return True

    def _fail(self, exc: BaseException) -> None:
        reason = _os_reason(exc) if isinstance(exc, OSError) else f'{type(exc).__name__}: {exc}'
        self.error = (f'writing {self.writer.path} failed ({reason}); recording stopped, '
                      f'{self.writer.stats.flushed} messages on disk')
        try:
            self.writer.close()
        except Exception:  # noqa: BLE001 - e.g. still no space for the footer
            self.writer.abort()
            self.error += (f'; the last file is incomplete: `water-tank bag repair '
                           f'{self.writer.path}` recovers what was flushed')

    def _run(self) -> None:
        while True:
            with self._cond:
                if not self._queue:
                    self._cond.wait(self.flush_period)
                item = self._queue.popleft() if self._queue else None
                if item is not None and item is not _STOP:
                    self._pending_bytes -= item[3]
                self._cond.notify_all()
            if item is None:
                if self.error is None:
                    self._idle_flush()  # outside the lock: producers never wait on the disk
                continue
            if item is _STOP:
                break
            if self.error is not None:
                self.dropped_after_error += 1
                continue
            self._write_one(item[0], item[1], item[2])
        if self.error is None:
            try:
                self.writer.close()
            except Exception as exc:  # noqa: BLE001
                self._fail(exc)

    def _idle_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self.flush_period:
            self._last_flush = now
            try:
                self.writer.flush()
            except Exception as exc:  # noqa: BLE001
                self._fail(exc)

    def close(self) -> None:
        """Write everything queued, then complete the bag (blocks until done)."""
        if self._closing:
            return
        if not self.threaded:
            self._closing = True
            if self.error is None:
                try:
                    self.writer.close()
                except Exception as exc:  # noqa: BLE001
                    self._fail(exc)
            return
        with self._cond:
            self._queue.append(_STOP)  # type: ignore[arg-type]
            self._closing = True
            self._cond.notify_all()
        self._thread.join()


__all__ = ['METADATA', 'STORAGES', 'BackgroundWriter', 'SplitWriter', 'WriterStats',
           'WriterTopic', 'adopt_split', 'dump_metadata', 'load_metadata', 'merge_metadata']
