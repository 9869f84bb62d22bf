"""Shared fixtures and builders: DDS on this machine, a ROS domain per test, nodes, messages."""

from __future__ import annotations

import itertools
import os

# Every DDS participant of the suite (this process and the nodes it starts) stays on this
# machine. Set before anything imports rclpy.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import pytest  # noqa: E402

from rosfixtures import NodeProcess, RosClient  # noqa: E402

# Domain ids 1..100 (safe with Linux's ephemeral port range); start where this pid points so
# two suites running at once (a developer and CI) are unlikely to share one.
_DOMAINS = itertools.count((os.getpid() * 7) % 100)


def next_domain() -> int:
    """A domain id no earlier test of this session used."""
    return 1 + next(_DOMAINS) % 100


@pytest.fixture
def domain() -> int:
    """This test's own ROS_DOMAIN_ID."""
    return next_domain()


@pytest.fixture
def ros(domain):
    """An rclpy client (own context) on this test's domain."""
    client = RosClient(domain)
    yield client
    client.close()


@pytest.fixture
def start_node(domain, tmp_path):
    """Start water_tank_sim node processes on this test's domain; stopped at teardown."""
    procs: list[NodeProcess] = []

    def start(*ros_args: str, namespace: str | None = None, **params) -> NodeProcess:
        proc = NodeProcess(domain, params, namespace=namespace, extra=ros_args,
                           log_path=tmp_path / f'node{len(procs)}.log')
        procs.append(proc)
        return proc

    yield start
    for p in procs:
        p.stop()


# ----------------------------------------------------------------------- shared builders
def string_cdr(text: str) -> bytes:
    """CDR bytes of a std_msgs/String (rosbags), as the bag writer tests write them."""
    import msg_adapters as ma

    ts = ma.rosbags_types().typestore
    return bytes(ts.serialize_cdr(ts.types['std_msgs/msg/String'](data=text),
                                  'std_msgs/msg/String'))


def diag_values(box: list) -> dict[str, str]:
    """key -> value of the last received DiagnosticArray's first status ({} before any)."""
    return {kv.key: kv.value for kv in box[-1].status[0].values} if box else {}
