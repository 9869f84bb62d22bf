"""What one subscribed Foxglove client costs the node's tick (20k balls): a benchmark row.

`water-tank bench foxglove_cost [--particles N] [--rounds R] [--ticks T]`: one node in this
process with its Foxglove server on; a DDS subscriber to `particles` in a second process (so
the cloud is built and published in both modes); a WebSocket client in a third process that
subscribes to `/particles` and `/tank/pose` in mode B and unsubscribes in mode A. Blocks of T
ticks alternate A, B, A, B ... (R rounds); the row compares the median tick times.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

CLIENT = r'''
import json, select, sys, time
from websockets.sync.client import connect
ws = connect(f"ws://127.0.0.1:{sys.argv[1]}", subprotocols=["foxglove.sdk.v1"], max_size=None,
             close_timeout=1).__enter__()
chans, got = {}, 0
while True:
    r, _, _ = select.select([sys.stdin], [], [], 0)
    if r:
        cmd = sys.stdin.readline().strip()
        if cmd == "s":
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": chans[t]}
                for i, t in ((1, "/particles"), (2, "/tank/pose"))]}))
        elif cmd == "u":
            ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [1, 2]}))
        elif cmd == "n":
            print(got, flush=True)
        else:
            break
    try:
        m = ws.recv(timeout=0.01)
    except TimeoutError:
        continue
    if isinstance(m, str):
        j = json.loads(m)
        if j["op"] == "advertise":
            chans.update({c["topic"]: c["id"] for c in j["channels"]})
            print("ready", flush=True)
    else:
        got += 1
ws.close()
'''

DDS_SUB = r'''
import rclpy
from sensor_msgs.msg import PointCloud2
rclpy.init()
n = rclpy.create_node("foxglove_cost_sub")
n.create_subscription(PointCloud2, "particles", lambda m: None, 2)
rclpy.spin(n)
'''


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def measure(particles: int = 20_000, rounds: int = 4, ticks: int = 15) -> dict:
    """Median tick [s] without (A) and with (B) one subscribed Foxglove client."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from water_tank_sim.node import WaterTankNode  # absolute: benchmarks may leave the package

    domain = int(os.environ.get('ROS_DOMAIN_ID', '160'))
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain))
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    side = max(2, round(particles ** (1 / 3)))
    port = _free_port()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = WaterTankNode(context=ctx, parameter_overrides=[
        Parameter('scene', value='cube_drop'), Parameter('radius', value=0.3 / side),
        Parameter('block', value=[float(side)] * 3),
        Parameter('max_particles', value=side ** 3 + 100),
        Parameter('status_period', value=0.0), Parameter('foxglove_port', value=port)])
    node.timer.cancel()
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    sub = subprocess.Popen([sys.executable, '-c', DDS_SUB], env=env)
    client = subprocess.Popen([sys.executable, '-c', CLIENT, str(port)], env=env, text=True,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        assert client.stdout.readline().strip() == 'ready'
        end = time.monotonic() + 30
        while node.pub_cloud.get_subscription_count() == 0 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        times: dict[str, list[float]] = {'A': [], 'B': []}

        def block(mode: str, n: int, keep: bool = True) -> None:
            client.stdin.write('s\n' if mode == 'B' else 'u\n')
            client.stdin.flush()
            wait_end = time.monotonic() + 5
            while node.foxglove.wants('particles') != (mode == 'B'):
                executor.spin_once(timeout_sec=0.01)
                assert time.monotonic() < wait_end, 'the client did not (un)subscribe'
            for _ in range(n):
                t0 = time.perf_counter()
                node._tick()
                dt = time.perf_counter() - t0
                if keep:
                    times[mode].append(dt)
                executor.spin_once(timeout_sec=0.0)
        block('A', 5, keep=False)  # warm up (first ticks load the kernels)
        for _ in range(rounds):
            block('A', ticks)
            block('B', ticks)
        client.stdin.write('n\n')
        client.stdin.flush()
        received = int(client.stdout.readline())
        a, b = float(np.median(times['A'])), float(np.median(times['B']))
        return {'particles': node.sim.state.n, 'ticks_per_mode': rounds * ticks,
                'tick_without_client_s': a, 'tick_with_client_s': b, 'ratio': b / a,
                'client_messages': received}
    finally:
        for proc in (client, sub):
            proc.kill()
            proc.wait(10)
        node.close()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def row(r: dict) -> str:
    """One line for a report."""
    return (f'foxglove client cost: {r["particles"]} balls, median tick '
            f'{r["tick_without_client_s"] * 1e3:.2f} ms without a Foxglove client, '
            f'{r["tick_with_client_s"] * 1e3:.2f} ms with one subscribed to /particles + '
            f'/tank/pose: x{r["ratio"]:.3f} (target <= 1.10; {r["ticks_per_mode"]} ticks each, '
            f'interleaved; the client got {r["client_messages"]} messages)')


def main(argv: list[str] | None = None) -> int:
    """`water-tank bench foxglove_cost`."""
    p = argparse.ArgumentParser(prog='water-tank bench foxglove_cost', description=__doc__)
    p.add_argument('--particles', type=int, default=20_000)
    p.add_argument('--rounds', type=int, default=4)
    p.add_argument('--ticks', type=int, default=15, help='ticks per block')
    p.add_argument('--json', action='store_true', help='print the row as JSON')
    args = p.parse_args(argv)
    r = measure(args.particles, args.rounds, args.ticks)
    print(json.dumps(r) if args.json else row(r))
    return 0


if __name__ == '__main__':
    sys.exit(main())
