"""bags.resim: a recorded run is rebuilt from its bag, bit-identical, or the difference."""

from __future__ import annotations

import json

import pytest
from bagscript import record_scripted

from water_tank_sim import cli
from water_tank_sim.bags.errors import ResimError
from water_tank_sim.bags.layout import CUSTOM_DATA_KEY
from water_tank_sim.bags.resim import resim
from water_tank_sim.bags.writer import dump_metadata, load_metadata


@pytest.fixture(scope='module')
def scripted(tmp_path_factory):
    """The scripted run (every input kind, config changes, pause, reset), in 0.2 s files."""
    path = tmp_path_factory.mktemp('resim') / 'run'
    sim = record_scripted(path, split_duration=0.2)
    return path, sim


def test_scripted_run_resims_bit_identical(scripted):
    """Every recorded cloud (31: 30 steps + 1 published while paused) is reproduced exactly."""
    path, _ = scripted
    report = resim(path)
    assert report.ok, report.summary()
    assert (report.steps, report.compared, report.matched, report.skipped) == (30, 31, 31, 0)
    assert report.complete and report.max_abs_diff == 0.0
    assert report.events == 13  # every event but the end mark


def test_resim_out_is_itself_a_reproducible_recording(scripted, tmp_path):
    """--out records the re-simulation with the same layout; it resims too."""
    path, _ = scripted
    assert resim(path, out=tmp_path / 'again').ok
    again = resim(tmp_path / 'again')
    assert again.ok and again.compared == 31


def test_cli_resim_exit_codes(tmp_path, capsys):
    """Exit 0 when it matches; 1 naming the first differing step when the config was changed."""
    bag = tmp_path / 'rain'
    assert cli.main(['run', '--scene', 'rain', '--duration', '0.5', '--bag', str(bag)]) == 0
    assert cli.main(['resim', str(bag)]) == 0
    assert 'OK: the re-simulation reproduces the recording' in capsys.readouterr().out
    # Claim another gravity than the run had: every cloud differs, from the first step on.
    meta = load_metadata(bag / 'metadata.yaml')
    payload = json.loads(meta['custom_data'][CUSTOM_DATA_KEY])
    payload['config']['gravity'] = 9.8
    meta['custom_data'][CUSTOM_DATA_KEY] = json.dumps(payload)
    dump_metadata(bag, meta)
    assert cli.main(['resim', str(bag)]) == 1
    out = capsys.readouterr().out
    assert 'MISMATCH: 30 clouds differ' in out and 'step 1: data differ' in out
    assert cli.main(['resim', str(bag), '--tolerance', '0.01']) == 0


def test_a_bag_without_configuration_is_refused(tmp_path):
    """Only water_tank_sim bags can be re-simulated."""
    from water_tank_sim.bags.layout import QOS_DEFAULT
    from water_tank_sim.bags.writer import SplitWriter, WriterTopic
    w = SplitWriter(tmp_path / 'other', [WriterTopic('/x', 'std_msgs/msg/String',
                                                     (QOS_DEFAULT.to_rosbags(),))])
    w.open()
    w.close()
    with pytest.raises(ResimError, match='no recorded configuration'):
        resim(tmp_path / 'other')


def _mark_format(bag, fmt: str, scene: str | None = None) -> None:
    """Rewrite a bag's recorded payload as an older format would have it (and its scene)."""
    meta = load_metadata(bag / 'metadata.yaml')
    payload = json.loads(meta['custom_data'][CUSTOM_DATA_KEY])
    payload['format'] = fmt
    if scene is not None:
        payload['scene'] = payload['config']['scene'] = scene
    meta['custom_data'][CUSTOM_DATA_KEY] = json.dumps(payload)
    dump_metadata(bag, meta)


def test_a_format_1_bag_resims_under_its_scenes_new_names(tmp_path):
    """Bags of format 1 named pbf's scenes without a suffix (`tilt` was today's `tilt_pbf`):
    resim maps the name and reproduces the run byte for byte (unmapped, `tilt` would be flip);
    an old `*_flip` name typed today is refused with its new name."""
    from water_tank_sim.bags.layout import FORMAT_1
    from water_tank_sim.config import make_config
    from water_tank_sim.errors import ConfigError

    bag = tmp_path / 'old'
    assert cli.main(['run', '--scene', 'tilt_pbf', '--duration', '0.25', '--set',
                     'radius=0.05', '--bag', str(bag)]) == 0
    _mark_format(bag, FORMAT_1, scene='tilt')
    report = resim(bag)
    assert report.ok and report.compared == 15, report.summary()
    with pytest.raises(ConfigError, match="'tilt_flip' is now called 'tilt'"):
        make_config({'scene': 'tilt_flip'})


def test_a_flip_bag_from_before_the_parallel_transfers_is_refused_with_the_reason(tmp_path):
    """Format 3 recorded flip before its P2G summed by slabs: resim says so instead of
    reporting a mismatch; the same bag marked today's format re-simulates."""
    from water_tank_sim.bags.layout import FORMAT_3

    bag = tmp_path / 'flip'
    assert cli.main(['run', '--scene', 'tilt', '--duration', '0.1', '--set', 'radius=0.05',
                     '--bag', str(bag)]) == 0
    assert resim(bag).ok
    _mark_format(bag, FORMAT_3)
    with pytest.raises(ResimError, match="before flip's particle-to-grid transfer"):
        resim(bag)


def test_a_ball_bag_from_before_spin_is_refused_with_the_reason(tmp_path):
    """Format 2 recorded balls without spin: resim says so instead of reporting a mismatch
    (a water bag of format 2 still re-simulates, as the format-1 test shows for format 1)."""
    from water_tank_sim.bags.layout import FORMAT_2

    bag = tmp_path / 'balls'
    assert cli.main(['run', '--scene', 'cube_drop', '--duration', '0.1', '--set',
                     'block=[2,2,2]', '--bag', str(bag)]) == 0
    assert resim(bag).ok
    _mark_format(bag, FORMAT_2)
    with pytest.raises(ResimError, match='when balls had no spin'):
        resim(bag)


def test_a_recording_cut_between_a_step_and_its_cloud_resims_with_nothing_skipped(tmp_path):
    """Ctrl-C can stop the node after a tick's step and before its cloud: the end event says
    so (cut) and resim looks for no cloud at that step, instead of counting a dropped one."""
    from water_tank_sim.bags.record import HeadlessRecorder
    from water_tank_sim.config import make_config
    from water_tank_sim.simulator import Simulator

    sim = Simulator(make_config({'scene': 'cube_drop', 'block': (2.0, 2.0, 2.0)}))
    rec = HeadlessRecorder(sim, tmp_path / 'cut')
    for _ in range(5):
        sim.step()
        rec.after_tick()
    sim.step()
    rec.recording.after_step()  # the stop comes here: a step, no cloud
    rec.close()
    report = resim(tmp_path / 'cut')
    assert report.ok and report.complete, report.summary()
    assert report.compared >= 5 and report.skipped == 0 and report.steps == 6
