"""The offline command line: `water-tank scenes|run|...`."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from . import jitcache
from .bags.errors import BagError
from .config import SPECS, Config, make_config
from .errors import ConfigError
from .scenes import COMPONENTS, SCENES


def parse_sets(items: Sequence[str]) -> dict[str, str]:
    """``['key=value', ...]`` -> dict; raises ConfigError on a malformed item."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition('=')
        if not sep or not key.strip():
            msg = f'--set {item!r}: expected key=value'
            raise ConfigError(msg)
        out[key.strip()] = value.strip()
    return out


def cmd_scenes(args: argparse.Namespace) -> int:
    """List the scenes and the components each uses."""
    for name, scene in SCENES.items():
        print(f'{name}: {scene.description}')
        print(f'    components: {", ".join(scene.components)}')
        if scene.overrides:
            ov = ', '.join(f'{k}={v}' for k, v in scene.overrides.items())
            print(f'    overrides: {ov}')
    if args.verbose:
        print('\ncomponents:')
        for k, v in COMPONENTS.items():
            print(f'  {k}: {v}')
        print('\nconfiguration keys (--set key=value):')
        for s in SPECS:
            print(f'  {s.name} (default {s.default!r}; {s.range_text()}): {s.description}')
    return 0


def scene_config(args: argparse.Namespace) -> Config:
    """The configuration of `--scene` with the `--set key=value` overrides (run, view)."""
    values: dict[str, object] = parse_sets(args.set or [])
    values['scene'] = args.scene
    return make_config(values)


def cmd_run(args: argparse.Namespace) -> int:
    """Run a scene headless, as fast as possible."""
    from .simulator import Simulator

    cfg = scene_config(args)
    sim = Simulator(cfg)
    notice = jitcache.cold_notice(sim.components)
    if notice:
        print(f'water-tank: {notice}', file=sys.stderr, flush=True)
    ticks = int(round(args.duration * cfg.rate_hz))
    recorder = None
    if args.bag:
        from .bags.record import HeadlessRecorder

        recorder = HeadlessRecorder(sim, args.bag, storage=args.storage, version=args.version,
                                    split_size=args.split_size,
                                    split_duration=args.split_duration)
    t0 = time.perf_counter()
    try:
        for _ in range(ticks):
            sim.step()
            if recorder is not None:
                recorder.after_tick()
    finally:
        if recorder is not None:
            recorder.close()
    wall = time.perf_counter() - t0
    out = sim.metrics()
    out['wall_time_s'] = wall
    out['real_time_factor'] = sim.time / wall if wall > 0 else None
    out['stage_time_s'] = dict(sim.stage_time)
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f'{k}: {v}')
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    """Run a scene in real time, served to Foxglove over a WebSocket (no DDS)."""
    from .live.view import View

    cfg = scene_config(args)
    try:
        view = View(cfg, host=args.host, port=args.port)
    except RuntimeError as exc:  # the SDK cannot bind
        print(f'water-tank view: cannot serve on {args.host}:{args.port}: {exc}', file=sys.stderr)
        return 2
    print(f'water-tank view: scene {args.scene}, serving on ws://{args.host}:{view.server.port} '
          f'(Foxglove: Open connection -> Foxglove WebSocket)', file=sys.stderr, flush=True)
    try:
        view.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        view.close()
    return 0


def cmd_bag_info(args: argparse.Namespace) -> int:
    """Print what a bag holds."""
    from .bags.info import bag_info, format_info

    info = bag_info(args.bag)
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def cmd_bag_repair(args: argparse.Namespace) -> int:
    """Rebuild a bag's metadata.yaml after a crash, recovering unfinished files."""
    from .bags.repair import repair

    print(repair(args.bag, version=args.version).summary())
    return 0


def cmd_bag_cost(args: argparse.Namespace) -> int:
    """Measure what recording costs per tick, with and without the writer thread."""
    from .bags.cost import report

    print(report(args.sizes, args.ticks))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Publish a bag on the ROS graph."""
    from .bags.replay import replay

    replay(args.bag, rate=args.rate, loop=args.loop, topics=args.topics, clock=args.clock,
           wait_for_subscribers=args.wait_for_subscribers,
           args=['water-tank', '--ros-args', *args.ros_args] if args.ros_args else ['water-tank'])
    return 0


def cmd_resim(args: argparse.Namespace) -> int:
    """Re-run a recorded simulation and compare it with the recording (exit 1 if different)."""
    from .bags.resim import resim

    report = resim(args.bag, out=args.out, tolerance=args.tolerance)
    print(report.summary())
    return 0 if report.ok else 1


def _size(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480) for `render --size`."""
    w, sep, h = text.lower().partition('x')
    try:
        size = (int(w), int(h))
    except ValueError:
        size = (0, 0)
    if not sep or min(size) < 16:
        msg = f'expected WIDTHxHEIGHT in pixels (each >= 16), e.g. 640x480, got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return size


def _pair(text: str) -> tuple[float, float]:
    """'0,2' -> (0.0, 2.0) for `render --color-range`."""
    try:
        lo, hi = (float(x) for x in text.split(','))
    except ValueError:
        msg = f'expected LO,HI, e.g. 0,2, got {text!r}'
        raise argparse.ArgumentTypeError(msg) from None
    return lo, hi


def cmd_render(args: argparse.Namespace) -> int:
    """Draw a recorded run: PNG (a frame or a contact sheet), GIF or MP4, and/or plots."""
    from pathlib import Path

    from .render import RenderError, RenderOptions, render_bag

    opts = RenderOptions(
        bag=Path(args.bag), out=Path(args.out) if args.out else None,
        plots=Path(args.plots) if args.plots else None, topic=args.topic, view=args.view,
        fps=args.fps, time=args.time, sheet=args.sheet, start=args.start, end=args.end,
        size=args.size, color=args.color, color_range=args.color_range, radius=args.radius,
        supersample=args.supersample, colors=args.colors, columns=args.columns,
        label=not args.no_label, progress=args.progress)
    try:
        result = render_bag(opts)
    except RenderError as exc:
        print(f'water-tank render: {exc}', file=sys.stderr)
        return 2
    print(result.summary())
    return 0


def _add_scenes(sub: Any) -> None:
    sp = sub.add_parser('scenes', help='list scenes and what each one uses')
    sp.add_argument('-v', '--verbose', action='store_true', help='also list every config key')
    sp.set_defaults(func=cmd_scenes)


def _add_run(sub: Any) -> None:
    rp = sub.add_parser('run', help='run a scene headless, as fast as possible')
    rp.add_argument('--scene', default='cube_drop', help='scene name (see `water-tank scenes`)')
    rp.add_argument('--duration', type=float, default=1.0, help='simulated seconds')
    rp.add_argument('--set', action='append', metavar='KEY=VALUE',
                    help='override a configuration key (repeatable)')
    rp.add_argument('--json', action='store_true', help='print one JSON object')
    rp.add_argument('--bag', help='record the run to this rosbag2 directory')
    rp.add_argument('--storage', default='mcap', choices=('mcap', 'sqlite3'))
    rp.add_argument('--version', type=int, default=9, choices=(8, 9), help='rosbag2 version')
    rp.add_argument('--split-size', type=int, default=0, metavar='BYTES',
                    help='start a new bag file after this many bytes (0: never)')
    rp.add_argument('--split-duration', type=float, default=0.0, metavar='S',
                    help='start a new bag file after this much sim time (0: never)')
    rp.set_defaults(func=cmd_run)


def _add_view(sub: Any) -> None:
    vp = sub.add_parser('view', help='run a scene live for Foxglove (WebSocket, no DDS)')
    vp.add_argument('--scene', default='cube_drop', help='scene name (see `water-tank scenes`)')
    vp.add_argument('--port', type=int, default=8765, help='WebSocket port (0: any free port)')
    vp.add_argument('--host', default='127.0.0.1',
                    help='address to bind (default 127.0.0.1: this machine only)')
    vp.add_argument('--duration', type=float, default=0.0, metavar='S',
                    help='stop after S simulated seconds (default 0: until Ctrl-C)')
    vp.add_argument('--set', action='append', metavar='KEY=VALUE',
                    help='override a configuration key (repeatable)')
    vp.set_defaults(func=cmd_view)


def _add_bag(sub: Any) -> None:
    bp = sub.add_parser('bag', help='inspect or repair a bag')
    bsub = bp.add_subparsers(dest='bag_command', required=True)
    ip = bsub.add_parser('info', help='topics, counts, duration, scene, configuration')
    ip.add_argument('bag', help='bag directory (or one .mcap / .db3 file)')
    ip.add_argument('--json', action='store_true', help='print one JSON object')
    ip.set_defaults(func=cmd_bag_info)
    fp = bsub.add_parser('repair', help='rebuild metadata.yaml after a crash (kill -9, power '
                         'loss), recovering what an unfinished file holds')
    fp.add_argument('bag', help='bag directory')
    fp.add_argument('--version', type=int, choices=(8, 9),
                    help='rosbag2 version of the rebuilt metadata (default: as recorded)')
    fp.set_defaults(func=cmd_bag_repair)
    cp = bsub.add_parser('cost', help='measure the per-tick cost of recording (node path)')
    cp.add_argument('--sizes', nargs='+', default=['10k', '100k'], choices=('10k', '100k'))
    cp.add_argument('--ticks', type=int, default=10, help='ticks per mode')
    cp.set_defaults(func=cmd_bag_cost)


def _add_replay(sub: Any) -> None:
    pp = sub.add_parser('replay', help='publish a bag on the ROS graph with its timing and QoS')
    pp.add_argument('bag', help='bag directory')
    pp.add_argument('--rate', type=float, default=1.0, help='playback speed factor')
    pp.add_argument('--loop', action='store_true', help='start over at the end')
    pp.add_argument('--topics', nargs='+', metavar='T', help='only these topics')
    pp.add_argument('--clock', action='store_true', help='publish /clock from bag time')
    pp.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='S',
                    help='wait up to S seconds until every topic has a subscriber')
    pp.add_argument('--ros-args', nargs=argparse.REMAINDER, dest='ros_args',
                    help='ROS arguments (e.g. remapping), passed to rclpy')
    pp.set_defaults(func=cmd_replay)


def _add_resim(sub: Any) -> None:
    sp = sub.add_parser('resim', help='re-run a recorded simulation and check it matches')
    sp.add_argument('bag', help='bag directory')
    sp.add_argument('--out', metavar='BAG2', help='also record the re-simulation here')
    sp.add_argument('--tolerance', type=float, default=0.0, metavar='M',
                    help='allowed position difference [m] (default 0: bit-identical)')
    sp.set_defaults(func=cmd_resim)


def _add_render(sub: Any) -> None:
    dp = sub.add_parser('render', help='draw a recorded run: PNG, GIF or MP4, diagnostics plots')
    dp.add_argument('bag', help='bag directory (recorded by the node or `run --bag`)')
    dp.add_argument('-o', '--out', metavar='OUT',
                    help='.png (last frame, --time T, --sheet N; a name with {frame} writes '
                    'every frame), .gif or .mp4')
    dp.add_argument('--plots', metavar='PNG', help='also plot the diagnostics over time here')
    dp.add_argument('--topic', default='particles', help='PointCloud2 topic (default particles)')
    dp.add_argument('--view', default='iso', choices=('iso', 'front', 'top'),
                    help='fixed camera: iso (perspective), front (from -y), top (from +z)')
    dp.add_argument('--fps', type=float, default=0.0, metavar='F',
                    help='frames per second of bag time (default: GIF 15, MP4 30)')
    dp.add_argument('--time', type=float, metavar='T', help='the frame nearest T [s] only')
    dp.add_argument('--sheet', type=int, default=0, metavar='N',
                    help='a PNG contact sheet of N frames evenly spaced in time')
    dp.add_argument('--columns', type=int, metavar='C', help='tiles per row of --sheet')
    dp.add_argument('--start', type=float, metavar='S', help='from this bag time [s]')
    dp.add_argument('--end', type=float, metavar='S', help='until this bag time [s]')
    dp.add_argument('--size', type=_size, default=(640, 480), metavar='WxH',
                    help='frame size in pixels (default 640x480)')
    dp.add_argument('--color', default='auto', metavar='MODE',
                    help='auto (the packed rgb field, else depth), rgb, depth (from the camera), '
                    'height (below the highest particle), or a field name such as speed')
    dp.add_argument('--color-range', type=_pair, metavar='LO,HI',
                    help='value range of a field colour map (default: the first frame)')
    dp.add_argument('--radius', type=float, metavar='M',
                    help='particle radius [m] (default: the radius field, else the recorded '
                    'configuration)')
    dp.add_argument('--supersample', type=int, default=1, metavar='K',
                    help='anti-alias: draw K times larger and average down (default 1)')
    dp.add_argument('--colors', type=int, default=-1, metavar='N',
                    help='palette size of PNG/GIF (small files; default: PNG full colour, '
                    'GIF 128)')
    dp.add_argument('--no-label', action='store_true', help='no caption and axes triad')
    dp.add_argument('--progress', action=argparse.BooleanOptionalAction, default=None,
                    help='progress bar on stderr (default: when stderr is a terminal)')
    dp.set_defaults(func=cmd_render)


def _add_bench(sub: Any) -> None:
    np_ = sub.add_parser('bench', help='benchmarks: perf, accuracy (work-precision), stability')
    np_.add_argument('kind', choices=('perf', 'accuracy', 'stability', 'soak', 'foxglove_cost'))
    np_.add_argument('rest', nargs=argparse.REMAINDER,
                     help='options of that benchmark (--quick, --out DIR, ...; see --help)')
    np_.set_defaults(func=cmd_bench)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `water-tank`: one helper adds each subcommand."""
    p = argparse.ArgumentParser(prog='water-tank', description=__doc__)
    sub = p.add_subparsers(dest='command', required=True)
    for add in (_add_scenes, _add_run, _add_view, _add_bag, _add_replay, _add_resim,
                _add_render, _add_bench):
        add(sub)
    return p


def benchmarks_dir() -> Path | None:
    """The checkout's top-level benchmarks/ (next to this package), or None when the package
    is installed without its source tree (benchmarks are not part of the installed package)."""
    root = Path(__file__).resolve().parents[1]
    return root if (root / 'benchmarks' / '__init__.py').is_file() else None


def cmd_bench(args: argparse.Namespace) -> int:
    """Run one benchmark of the checkout with its own options; its exit code is the command's."""
    import importlib

    root = benchmarks_dir()
    if root is None:
        print('water-tank: bench runs the benchmarks of a source checkout (benchmarks/ next '
              'to water_tank_sim/), and none was found next to '
              f'{Path(__file__).resolve().parent}; run it from a clone installed with '
              '`make setup` (pip install -e .)', file=sys.stderr)
        return 2
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    module = importlib.import_module(f'benchmarks.{args.kind}')
    return int(module.main(list(args.rest)) or 0)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `water-tank`."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ConfigError, BagError) as exc:
        print(f'water-tank: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
