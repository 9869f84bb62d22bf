"""Process and rclpy helpers for tests that talk to the real node over real DDS."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy


def ros_env(domain: int) -> dict[str, str]:
    """Environment of a DDS process of this suite: localhost only, its own domain."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(domain)
    env.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '0')
    return env


def _param_text(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(_param_text(v) for v in value) + ']'
    if isinstance(value, str):
        return value if value else "''"
    return repr(value)


class NodeProcess:
    """A node as a separate process: `python -m <module> --ros-args ...` (by default the
    water_tank_sim node)."""

    def __init__(self, domain: int, params: dict[str, Any], namespace: str | None = None,
                 extra: tuple[str, ...] = (), log_path: Path | None = None,
                 module: str = 'water_tank_sim.node') -> None:
        args = [sys.executable, '-m', module, '--ros-args']
        for k, v in params.items():
            args += ['-p', f'{k}:={_param_text(v)}']
        if namespace:
            args += ['-r', f'__ns:={namespace}']
        args += list(extra)
        self.log_path = log_path
        self._log = open(log_path, 'w') if log_path else subprocess.DEVNULL
        self.proc = subprocess.Popen(args, env=ros_env(domain), stdout=self._log,
                                     stderr=subprocess.STDOUT)

    def log(self) -> str:
        """What the node printed so far."""
        return self.log_path.read_text() if self.log_path else ''

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Stop with a signal (Ctrl-C by default) and return the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._log is not subprocess.DEVNULL:
            self._log.close()
        return self.proc.returncode


def run_replay(ros: RosClient, domain: int, bag: Any, *args: str,
               timeout: float = 60.0) -> str:
    """Run `water-tank replay BAG ARGS...` on ``domain`` to its end while ``ros`` spins (its
    subscribers collect what is played); returns what it printed, after asserting exit 0."""
    proc = subprocess.Popen(
        [sys.executable, '-m', 'water_tank_sim.cli', 'replay', str(bag), *args],
        env=ros_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        ros.wait_for(lambda: proc.poll() is not None, timeout, 'replay to finish')
        ros.spin(0.5)
    finally:
        if proc.poll() is None:
            proc.kill()
    out = proc.stdout.read()
    assert proc.returncode == 0, out
    return out


def latched_qos() -> QoSProfile:
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class RosClient:
    """An rclpy node in its own context on one domain, with small waiting helpers."""

    def __init__(self, domain: int, name: str = 'test_client') -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.messages: dict[str, list[Any]] = {}

    def subscribe(self, topic: str, msg_type: Any, qos: Any = 10) -> list[Any]:
        """Collect every message on ``topic`` into the returned list."""
        box = self.messages.setdefault(topic, [])
        self.node.create_subscription(msg_type, topic, box.append, qos)
        return box

    def publisher(self, topic: str, msg_type: Any, qos: Any = 10) -> Any:
        return self.node.create_publisher(msg_type, topic, qos)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def wait_for(self, predicate: Callable[[], bool], timeout: float = 20.0,
                 what: str = 'condition') -> None:
        """Spin until ``predicate()`` is true; fail the test with ``what`` on timeout."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return
            self.executor.spin_once(timeout_sec=0.02)
        raise AssertionError(f'timed out after {timeout:g} s waiting for {what}')

    def call(self, srv_type: Any, name: str, request: Any = None, timeout: float = 20.0) -> Any:
        """Call a service and return its response."""
        cli = self.node.create_client(srv_type, name)
        self.wait_for(cli.service_is_ready, timeout, f'service {name}')
        future = cli.call_async(request if request is not None else srv_type.Request())
        self.wait_for(future.done, timeout, f'response of {name}')
        self.node.destroy_client(cli)
        return future.result()

    def publish_until(self, pub: Any, msg: Any, predicate: Callable[[], bool],
                      timeout: float = 20.0, what: str = 'effect', period: float = 0.2) -> None:
        """Publish ``msg`` every ``period`` until ``predicate()``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            pub.publish(msg)
            self.spin(period)
            if predicate():
                return
        raise AssertionError(f'timed out after {timeout:g} s waiting for {what}')

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
