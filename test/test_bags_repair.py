"""bags.repair: after kill -9 the completed files are readable; repair recovers the rest."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time

import pytest
from rosbags.rosbag2 import Reader

import msg_adapters as ma
from conftest import string_cdr
from water_tank_sim import cli
from water_tank_sim.bags.errors import RepairError
from water_tank_sim.bags.layout import QOS_DEFAULT
from water_tank_sim.bags.repair import repair
from water_tank_sim.bags.resim import resim
from water_tank_sim.bags.writer import SplitWriter, WriterTopic, load_metadata

TS = ma.rosbags_types().typestore
TOPICS = [WriterTopic('/a', 'std_msgs/msg/String', (QOS_DEFAULT.to_rosbags(),))]
MS = 1_000_000


def _texts(path) -> list[str]:
    with Reader(path) as r:
        return [TS.deserialize_cdr(d, c.msgtype).data for c, _, d in r.messages()]


def _crashed_bag(tmp_path, storage: str, flushed: int, unflushed: int, split: bool = True):
    """A bag as kill -9 leaves it: a snapshot of the directory while the writer is open."""
    w = SplitWriter(tmp_path / 'live' / 'bag', TOPICS, storage=storage,
                    split_duration_ns=100 * MS if split else 0)
    w.open()
    n = 0
    for i in range(flushed):
        w.write('/a', i * 10 * MS if split else i, string_cdr(f'm{n}'))
        n += 1
    w.flush()
    for i in range(unflushed):
        w.write('/a', (flushed + i) * 10 * MS if split else flushed + i, string_cdr(f'm{n}'))
        n += 1
    crashed = tmp_path / 'bag'
    shutil.copytree(w.path, crashed)  # the disk at the moment of the kill
    w.abort()
    return crashed


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_completed_files_are_readable_and_repair_recovers_the_flushed_rest(tmp_path, storage):
    """Splits 0-2 complete and listed; repair adds the flushed part of split 3, in order."""
    bag = _crashed_bag(tmp_path, storage, flushed=35, unflushed=3)
    assert _texts(bag) == [f'm{i}' for i in range(30)]  # three files of 10, readable as is
    report = repair(bag)
    assert report.files == [f'bag_{i}.{"mcap" if storage == "mcap" else "db3"}'
                            for i in range(4)]
    assert report.recovered == {report.files[-1]: 5}
    assert _texts(bag) == [f'm{i}' for i in range(35)]
    assert not (bag / 'bag_3').exists()
    assert 'recovered 5 messages' in report.summary()


def test_a_truncated_mcap_chunk_is_dropped_and_reported(tmp_path):
    """A file cut in the middle of its last chunk: earlier chunks recovered, the rest reported."""
    w = SplitWriter(tmp_path / 'live' / 'bag', TOPICS)
    w.open()
    live = w.path / 'bag_0' / 'bag_0.mcap'
    sizes = []
    for i in range(20):
        w.write('/a', i, string_cdr(f'm{i}'))
        if i in (9, 19):
            w.flush()
            sizes.append(live.stat().st_size)
    crashed = tmp_path / 'bag'
    shutil.copytree(w.path, crashed)
    w.abort()
    part = crashed / 'bag_0' / 'bag_0.mcap'
    part.write_bytes(part.read_bytes()[:sum(sizes) // 2])  # the second chunk is cut short
    report = repair(crashed)
    assert report.recovered == {'bag_0.mcap': 10}
    assert report.dropped_bytes['bag_0.mcap'] > 0
    assert _texts(crashed) == [f'm{i}' for i in range(10)]


def test_a_finished_file_not_yet_moved_is_adopted(tmp_path):
    """Killed between completing a file and listing it: repair just lists it."""
    w = SplitWriter(tmp_path / 'live' / 'bag', TOPICS)
    w.open()
    for i in range(5):
        w.write('/a', i, string_cdr(f'm{i}'))
    w._split.writer.close()  # the file is complete in its scratch directory ...
    crashed = tmp_path / 'bag'
    shutil.copytree(w.path, crashed)  # ... when the process dies
    report = repair(crashed)
    assert report.files == ['bag_0.mcap'] and not report.recovered
    assert _texts(crashed) == [f'm{i}' for i in range(5)]


@pytest.mark.parametrize(('storage', 'version'), [('mcap', 9), ('sqlite3', 8)])
def test_repair_of_a_complete_bag_rewrites_the_same_metadata(tmp_path, storage, version):
    """Rebuilt from the files alone, metadata.yaml comes out as the writer wrote it."""
    w = SplitWriter(tmp_path / 'bag', TOPICS, storage=storage, version=version,
                    split_duration_ns=100 * MS, custom_data={'k': 'v'})
    w.open()
    for i in range(25):
        w.write('/a', i * 10 * MS, string_cdr(f'm{i}'))
    w.close()
    before = load_metadata(tmp_path / 'bag' / 'metadata.yaml')
    repair(tmp_path / 'bag')
    assert load_metadata(tmp_path / 'bag' / 'metadata.yaml') == before


def test_repair_refuses_what_is_not_a_bag(tmp_path):
    """A missing path or a directory without storage files."""
    with pytest.raises(RepairError, match='not a bag directory'):
        repair(tmp_path / 'nope')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(RepairError, match='no storage files'):
        repair(tmp_path / 'empty')


def test_kill9_of_a_headless_recording(tmp_path):
    """`water-tank run --bag` killed with SIGKILL: listed files readable; repair; resim OK."""
    bag = tmp_path / 'run'
    proc = subprocess.Popen([sys.executable, '-m', 'water_tank_sim.cli', 'run', '--scene',
                             'rain', '--duration', '600', '--bag', str(bag),
                             '--split-duration', '20'], stdout=subprocess.DEVNULL)
    # Kill once the first file is complete and the second one has been flushed (every 1 s).
    in_progress = bag / 'run_1' / 'run_1.mcap'
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        if in_progress.exists() and in_progress.stat().st_size > 4096:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    listed = load_metadata(bag / 'metadata.yaml')['message_count']
    with Reader(bag) as r:
        assert sum(1 for _ in r.messages()) == listed > 0
    assert cli.main(['bag', 'repair', str(bag)]) == 0
    after = load_metadata(bag / 'metadata.yaml')['message_count']
    assert after > listed
    with Reader(bag) as r:
        events = [json.loads(TS.deserialize_cdr(d, c.msgtype).data) for c, _, d in
                  r.messages() if c.topic.endswith('/events')]
    assert not any(e['kind'] == 'end' for e in events)  # it was killed
    report = resim(bag)
    assert report.ok and not report.complete and report.compared > 30, report.summary()


class _SmallDisk:
    """A 2 MB filesystem: a real tmpfs when this process may mount one, else a 2 MB file-size
    limit (RLIMIT_FSIZE) on the processes run through it (writes past it fail with EFBIG)."""

    SIZE = 2 * 2**20

    def __init__(self, root) -> None:
        self.path = root / 'disk'
        self.path.mkdir()
        self.tmpfs = subprocess.run(['mount', '-t', 'tmpfs', '-o', f'size={self.SIZE}', 'tmpfs',
                                     str(self.path)], capture_output=True).returncode == 0
        self.full = True

    def run(self, *args: str) -> subprocess.CompletedProcess:
        def limit() -> None:  # pragma: no cover - runs in the child
            import resource
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (self.SIZE, self.SIZE))
        pre = None if (self.tmpfs or not self.full) else limit
        return subprocess.run([sys.executable, '-m', 'water_tank_sim.cli', *args],
                              capture_output=True, text=True, preexec_fn=pre)

    def free(self) -> None:
        """Make room (grow the tmpfs; or lift the limit)."""
        if self.tmpfs:
            subprocess.run(['mount', '-o', f'remount,size={8 * self.SIZE}', str(self.path)],
                           check=True)
        self.full = False

    def close(self) -> None:
        if self.tmpfs:
            subprocess.run(['umount', '-l', str(self.path)], check=False)


def test_disk_full_then_repair_twice_loses_nothing(tmp_path):
    """Recorded onto a full disk; repair fails for lack of space and removes nothing; after
    making room the second repair recovers every flushed message and resim matches them."""
    disk = _SmallDisk(tmp_path)
    try:
        bag = disk.path / 'bag'
        disk.run('run', '--scene', 'rain', '--duration', '4', '--bag', str(bag))
        partial = bag / 'bag_0' / 'bag_0.mcap'
        assert partial.exists() and partial.stat().st_size >= disk.SIZE * 0.9
        before = partial.read_bytes()
        first = disk.run('bag', 'repair', str(bag))
        assert first.returncode != 0
        assert 'nothing was removed' in first.stderr, first.stderr
        assert partial.read_bytes() == before  # the data is still where it was
        assert not (bag / '.repair').exists()
        disk.free()
        report = repair(bag)
        assert report.recovered['bag_0.mcap'] > 50, report.summary()
        assert not (bag / 'bag_0').exists()
        again = repair(bag)  # and once more: a complete bag stays as it is
        assert again.messages == report.messages
        r = resim(bag)
        assert r.ok and r.compared > 20, r.summary()
    finally:
        disk.close()


def test_a_failed_rewrite_keeps_the_partial_copy_an_older_repair_moved_aside(tmp_path):
    """The state an older repair left (empty rewritten file in the scratch, the data in
    .NAME.partial): the copy with the messages is the one recovered."""
    bag = _crashed_bag(tmp_path, 'mcap', flushed=15, unflushed=0, split=False)
    scratch = bag / 'bag_0'
    (bag / '.bag_0.mcap.partial').write_bytes((scratch / 'bag_0.mcap').read_bytes())
    (scratch / 'bag_0.mcap').write_bytes(b'\x89MCAP0\r\n')  # what a rewrite cut by ENOSPC left
    report = repair(bag)
    assert report.recovered == {'bag_0.mcap': 15}
    assert _texts(bag) == [f'm{i}' for i in range(15)]
    assert not list(bag.glob('.*.partial'))


def test_a_truncated_finished_mcap_is_recovered(tmp_path):
    """A complete bag whose file was cut short (a copy that ran out of space): repair lists
    the messages of its readable chunks instead of 'no storage files'."""
    w = SplitWriter(tmp_path / 'bag', TOPICS)
    w.open()
    for i in range(30):
        w.write('/a', i, string_cdr(f'm{i}'))
        if i % 10 == 9:
            w.flush()
    w.close()
    f = tmp_path / 'bag' / 'bag_0.mcap'
    f.write_bytes(f.read_bytes()[:int(f.stat().st_size * 0.8)])
    assert cli.main(['bag', 'repair', str(tmp_path / 'bag')]) == 0
    texts = _texts(tmp_path / 'bag')
    assert len(texts) >= 10 and texts == [f"m{i}" for i in range(len(texts))]
