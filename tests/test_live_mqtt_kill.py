"""kill -9 of ``arxfdi monitor`` on a real Mosquitto broker: QoS 1 values are acknowledged only
once the commit that holds them is durable, so the broker delivers again whatever a killed
monitor had not stored, and the store ends exactly as an uninterrupted offline diagnosis."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest
from test_live_monitor import (
    assert_store_consistent,
    faulty_frame,
    offline_events,
    stored_events,
)
from test_live_mqtt import publish_rows, publisher, write_mqtt_case

from arxfdi.live.broker import Mosquitto, mosquitto_binary
from arxfdi.live.store import Store

if mosquitto_binary() is None:
    if os.environ.get("CI") == "true":
        raise RuntimeError("mosquitto is not installed: `make sysdeps` installs it (CI=true)")
    pytest.skip("mosquitto not installed (make sysdeps installs it)", allow_module_level=True)

pytestmark = pytest.mark.slow

KILLS = 6
N = 1500


def _monitor(cfg, store, log, *extra):
    return subprocess.Popen(
        [sys.executable, "-m", "arxfdi", "monitor", str(cfg), "--store", str(store),
         "--commits", "--quiet", *extra],
        stdout=subprocess.PIPE,
        stderr=log,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip


def _make_session(port: int, client_id: str, topic_filter: str) -> None:
    """The monitor's persistent session (its client id, QoS 1, never expiring), made by a
    client that leaves at once: the broker queues what is published until the monitor comes."""
    import paho.mqtt.client as mqtt
    from paho.mqtt.packettypes import PacketTypes
    from paho.mqtt.properties import Properties

    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id, protocol=mqtt.MQTTv5)
    props = Properties(PacketTypes.CONNECT)
    props.SessionExpiryInterval = 0xFFFFFFFF
    c.connect("127.0.0.1", port, keepalive=10, clean_start=False, properties=props)
    c.loop_start()
    try:
        granted = []
        c.on_subscribe = lambda *a: granted.append(a)
        c.subscribe(topic_filter, qos=1)
        deadline = time.monotonic() + 30
        while not granted and time.monotonic() < deadline:
            time.sleep(0.02)
        assert granted, "the session's subscription was not granted"
    finally:
        c.disconnect()
        c.loop_stop()


def _wait_commits(p: subprocess.Popen, n: int, timeout: float) -> int:
    """Read the monitor's ``--commits`` lines until ``n`` commits, its end or ``timeout``;
    how many it saw."""
    import select

    seen, buf, deadline = 0, b"", time.monotonic() + timeout
    fd = p.stdout.fileno()
    while seen < n and time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if not ready:
            continue
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        buf += chunk
        *lines, buf = buf.split(b"\n")
        seen += sum(line.startswith(b"commit ") for line in lines)
    return seen


def _stored_samples(store) -> int:
    if not store.exists():
        return 0
    con = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
    try:
        return int(con.execute("SELECT COUNT(*) FROM samples").fetchone()[0])
    except sqlite3.OperationalError:  # not created yet
        return 0
    finally:
        con.close()


@pytest.mark.parametrize("mqtt_client", ["lean", "paho"])
def test_kill_9_on_mqtt_loses_no_value(tmp_path, mqtt_client):
    rng = np.random.default_rng(20261218)
    frame = faulty_frame(n=N)
    broker = Mosquitto(tmp_path / "broker").start()
    store = tmp_path / "s.db"
    log = open(tmp_path / "monitor.log", "ab")
    pub = None
    try:
        cfg = write_mqtt_case(
            tmp_path, frame, broker.port, mqtt_client=mqtt_client, commit_interval=0.05
        )
        _make_session(broker.port, "arxfdi-test-monitor", "line1/#")
        pub = publisher(broker.port, "test-publisher-kill")
        for info in publish_rows(pub, frame, range(N)):  # queued by the broker for the session
            info.wait_for_publish(timeout=60)
        kills = 0
        for _ in range(4 * KILLS):
            if kills >= KILLS or _stored_samples(store) >= N:
                break
            p = _monitor(cfg, store, log)
            try:
                committed = _wait_commits(p, int(rng.integers(1, 4)), timeout=60.0)
                if p.poll() is None and committed:
                    time.sleep(float(rng.uniform(0.0, 0.05)))  # anywhere, even mid-commit
                    os.kill(p.pid, signal.SIGKILL)
                    kills += 1
            finally:
                if p.poll() is None:
                    p.kill()
                p.wait(timeout=60)
                p.stdout.close()
        # at least the first run is killed after its first commits (a fast machine may store
        # the rest of the backlog before the next run's kill: that is not a failure)
        assert kills >= 1, "the monitor was never killed"
        # the rest: runs of 10 s that stop by themselves (exit 0) until every sample is stored
        for _ in range(30):
            final = _monitor(cfg, store, log, "--for", "10s")
            final.communicate(timeout=120)
            assert final.returncode == 0, (tmp_path / "monitor.log").read_text()
            if _stored_samples(store) >= N:
                break
    finally:
        log.close()
        if pub is not None:
            pub.loop_stop()
            pub.disconnect()
        broker.stop()
    assert stored_events(store) == offline_events(tmp_path)
    with Store.open(store, readonly=True) as s:
        m = s.metrics()
    assert m["samples"] == N and m["missing"] == 0 and m["gaps"] == 0
    # what the broker sent again after a kill (DUP) is counted apart: nothing came late
    assert m["late"] == 0 and m["duplicates"] == 0
    assert_store_consistent(store)


@pytest.mark.parametrize("mqtt_client", ["lean", "paho"])
def test_the_broker_keeps_sending_while_acknowledgements_wait(tmp_path, mqtt_client):
    """Acknowledging after the commit needs the broker to send on while many QoS 1 messages
    are unacknowledged: each client says a Receive Maximum of 65,535 in its CONNECT, which
    Mosquitto 2 honours even with its default ``max_inflight_messages 20`` (a client that says
    none gets 20: the stream would stall between commits)."""
    from arxfdi.live.sources import MqttSource, PahoMqttSource

    broker = Mosquitto(tmp_path / "broker")
    broker.conf.write_text(
        broker.conf.read_text().replace("max_inflight_messages 0", "max_inflight_messages 20")
    )
    broker.start()
    kind = MqttSource if mqtt_client == "lean" else PahoMqttSource
    src = kind(
        f"mqtt://127.0.0.1:{broker.port}", {"t/x": "x"}, client_id="s", qos=1, reconnect=1.0,
        template="t/{signal}", ack="commit",
    )  # fmt: skip
    got: list[tuple] = []
    pub = None
    try:
        src.start(got.append)
        assert src.subscribed.wait(30), "not subscribed"
        pub = publisher(broker.port, "p")
        for info in [
            pub.publish("t/x", json.dumps({"ts": 1.7e9 + i, "value": 1.0}), qos=1)
            for i in range(2000)
        ]:
            info.wait_for_publish(timeout=60)

        def values() -> int:
            return sum(
                len(it[2]) if it[0] == "vals" else sum(x[0] == "v" for x in it[1])
                for it in list(got)
                if it[0] in ("vals", "many")
            )

        deadline = time.monotonic() + 30
        while values() < 2000 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert values() == 2000  # none acknowledged (release was never called), all delivered
    finally:
        src.stop()
        if pub is not None:
            pub.loop_stop()
            pub.disconnect()
        broker.stop()
