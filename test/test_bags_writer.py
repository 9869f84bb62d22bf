"""bags.writer: split files, atomic metadata, bad paths, full disk, a bounded background queue."""

from __future__ import annotations

import errno
import threading
import time

import pytest
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.storage_mcap import McapWriter

from water_tank_sim.bags.errors import RecordError
from water_tank_sim.bags.layout import QOS_DEFAULT
from water_tank_sim.bags.writer import BackgroundWriter, SplitWriter, WriterTopic, load_metadata

import msg_adapters as ma
from conftest import string_cdr

TS = ma.rosbags_types().typestore
TOPICS = [WriterTopic('/a', 'std_msgs/msg/String', (QOS_DEFAULT.to_rosbags(),)),
          WriterTopic('/b', 'std_msgs/msg/String', ())]
MS = 1_000_000


def _read(path) -> list[tuple[str, int, str]]:
    with Reader(path) as r:
        return [(c.topic, t, TS.deserialize_cdr(d, c.msgtype).data)
                for c, t, d in r.messages()]


@pytest.mark.parametrize(('storage', 'version'), [('mcap', 9), ('mcap', 8), ('sqlite3', 9),
                                                  ('sqlite3', 8)])
def test_split_by_duration_lists_every_file(tmp_path, storage, version):
    """Files of 100 ms bag time each, all listed in order; every message read back in order."""
    w = SplitWriter(tmp_path / 'bag', TOPICS, storage=storage, version=version,
                    split_duration_ns=100 * MS)
    w.open()
    sent = [('/a' if i % 3 else '/b', i * 25 * MS, f'm{i}') for i in range(20)]
    for topic, t, text in sent:
        w.write(topic, t, string_cdr(text))
    w.close()
    meta = load_metadata(tmp_path / 'bag' / 'metadata.yaml')
    ext = '.mcap' if storage == 'mcap' else '.db3'
    assert meta['relative_file_paths'] == [f'bag_{i}{ext}' for i in range(5)]
    assert meta['version'] == version and meta['storage_identifier'] == storage
    assert [f['message_count'] for f in meta['files']] == [4] * 5
    assert meta['message_count'] == 20 and meta['duration']['nanoseconds'] == 475 * MS
    assert sorted(p.name for p in (tmp_path / 'bag').iterdir()) == sorted(
        [*meta['relative_file_paths'], 'metadata.yaml'])
    assert _read(tmp_path / 'bag') == sent
    with Reader(tmp_path / 'bag') as r:
        qos = {c.topic: c.ext.offered_qos_profiles for c in r.connections}
    assert qos['/a'] == [QOS_DEFAULT.to_rosbags()] and qos['/b'] == []


def test_split_by_size_bounds_each_file(tmp_path):
    """No file holds much more than split_size bytes of messages."""
    w = SplitWriter(tmp_path / 'bag', TOPICS, split_size=10_000)
    w.open()
    for i in range(50):
        w.write('/a', i * MS, string_cdr('x' * 1000))
    w.close()
    meta = load_metadata(tmp_path / 'bag' / 'metadata.yaml')
    assert len(meta['files']) == 6
    assert all(f['message_count'] <= 9 for f in meta['files'])
    sizes = [(tmp_path / 'bag' / f).stat().st_size for f in meta['relative_file_paths']]
    assert max(sizes) < 10_000 + 8_000  # messages + schema, channels, index, footer
    assert len(_read(tmp_path / 'bag')) == 50


def test_existing_path_is_refused(tmp_path):
    """A bag never overwrites anything."""
    (tmp_path / 'bag').mkdir()
    with pytest.raises(RecordError, match='exists already, not overwriting'):
        SplitWriter(tmp_path / 'bag', TOPICS).open()


def test_unwritable_directory_is_refused():
    """A path that cannot be created is a clear start-up error."""
    with pytest.raises(RecordError, match='cannot create bag directory /proc/'):
        SplitWriter('/proc/water_tank_sim_bag', TOPICS).open()


def test_unknown_storage_and_version_are_refused(tmp_path):
    """Only mcap / sqlite3, versions 8 / 9."""
    with pytest.raises(RecordError, match='storage .* is not supported'):
        SplitWriter(tmp_path / 'bag', TOPICS, storage='rosbag1')
    with pytest.raises(RecordError, match='bag version 7 is not supported'):
        SplitWriter(tmp_path / 'bag', TOPICS, version=7)


def test_full_disk_at_start_is_a_clear_error(tmp_path, monkeypatch):
    """ENOSPC while creating the first file: an error naming it, and nothing left behind."""
    def no_space(self, path, compression):
        raise OSError(errno.ENOSPC, 'No space left on device')
    monkeypatch.setattr(McapWriter, '__init__', no_space)
    with pytest.raises(RecordError, match='no space left on device'):
        SplitWriter(tmp_path / 'bag', TOPICS).open()
    assert not (tmp_path / 'bag').exists()


def test_full_disk_mid_run_stops_recording_and_keeps_completed_files(tmp_path, monkeypatch):
    """ENOSPC after 25 messages: a warning text, later puts refused, completed files readable."""
    real_write = McapWriter.write
    calls = []

    def write(self, connection, timestamp, data):
        calls.append(timestamp)
        if len(calls) > 25:
            raise OSError(errno.ENOSPC, 'No space left on device')
        real_write(self, connection, timestamp, data)
    monkeypatch.setattr(McapWriter, 'write', write)
    w = SplitWriter(tmp_path / 'bag', TOPICS, split_duration_ns=100 * MS)
    bg = BackgroundWriter(w, bytes)
    for i in range(40):
        bg.put('/a', i * 10 * MS, string_cdr(f'm{i}'))
    bg.close()
    assert bg.error is not None and 'no space left on device' in bg.error
    assert 'recording stopped' in bg.error
    assert not bg.put('/a', 10**9, string_cdr('late'))
    got = _read(tmp_path / 'bag')
    assert [m[2] for m in got] == [f'm{i}' for i in range(len(got))]
    assert len(got) == 25  # the footer of the last file is written after the failure


def test_full_queue_drops_outputs_counts_them_and_keeps_critical(tmp_path, monkeypatch):
    """A slow disk: droppable messages are dropped and counted, critical ones all kept."""
    real_write = McapWriter.write
    gate = threading.Event()

    def slow(self, connection, timestamp, data):
        gate.wait(5)
        real_write(self, connection, timestamp, data)
    monkeypatch.setattr(McapWriter, 'write', slow)
    w = SplitWriter(tmp_path / 'bag', TOPICS)
    bg = BackgroundWriter(w, bytes, max_items=3)
    t0 = time.perf_counter()
    ok = [bg.put('/a', i, string_cdr(f'out{i}')) for i in range(20)]
    for i in range(5):
        assert bg.put('/b', 100 + i, string_cdr(f'event{i}'), critical=True)
    assert time.perf_counter() - t0 < 0.5  # never waits on the disk
    gate.set()
    bg.close()
    assert bg.dropped == ok.count(False) and bg.dropped >= 15
    got = _read(tmp_path / 'bag')
    assert [m[2] for m in got if m[0] == '/b'] == [f'event{i}' for i in range(5)]
    assert len([m for m in got if m[0] == '/a']) == ok.count(True)


def test_blocking_queue_waits_instead_of_dropping(tmp_path):
    """The headless recorder's queue (block=True) never drops."""
    w = SplitWriter(tmp_path / 'bag', TOPICS, storage='sqlite3')
    bg = BackgroundWriter(w, bytes, max_items=2, block=True)
    for i in range(200):
        assert bg.put('/a', i, string_cdr(f'm{i}'))
    bg.close()
    assert bg.dropped == 0 and len(_read(tmp_path / 'bag')) == 200


def test_flush_makes_the_file_in_progress_recoverable(tmp_path):
    """After flush the MCAP file on disk holds every message so far (chunk written)."""
    w = SplitWriter(tmp_path / 'bag', TOPICS)
    w.open()
    for i in range(10):
        w.write('/a', i * MS, string_cdr(f'm{i}'))
    scratch = tmp_path / 'bag' / 'bag_0' / 'bag_0.mcap'
    before = scratch.stat().st_size
    w.flush()
    assert scratch.stat().st_size > before + 10 * 20
    w.close()


def test_messages_counted_are_those_that_reached_the_file(tmp_path, monkeypatch):
    """The disk fills while a file is in progress and its end cannot be written: the writer's
    count of messages on disk (stats.flushed, diagnostics record_messages) is at most what
    `bag repair` recovers, and only flushes raise it."""
    from water_tank_sim.bags.repair import repair

    w = SplitWriter(tmp_path / 'bag', TOPICS)
    bg = BackgroundWriter(w, bytes, threaded=False)
    bg.flush_period = 3600.0  # flush only when asked
    for i in range(10):
        assert bg.put('/a', i * MS, string_cdr(f'm{i}'))
    w.flush()
    assert w.stats.flushed == 10
    for i in range(10, 30):
        assert bg.put('/a', i * MS, string_cdr(f'm{i}'))
    assert w.stats.messages == 30 and w.stats.flushed == 10

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, 'No space left on device')
    monkeypatch.setattr(McapWriter, 'write', full)
    monkeypatch.setattr(McapWriter, 'close', full)
    assert not bg.put('/a', 31 * MS, string_cdr('m31'))
    assert bg.error is not None and '10 messages on disk' in bg.error
    monkeypatch.undo()
    report = repair(tmp_path / 'bag')
    assert report.messages == w.stats.flushed == 10
