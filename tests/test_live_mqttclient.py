"""The lean MQTT 5 subscriber (arxfdi.live.mqtt): packet framing, and a real Mosquitto broker."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from arxfdi.live.broker import Mosquitto, mosquitto_binary
from arxfdi.live.mqtt import MqttProtocolError, MqttSubscriber, Packets, varint


def publish_packet(topic: str, payload: bytes, qos: int, mid: int = 0, props: bytes = b"") -> bytes:
    """A PUBLISH (MQTT 5, 3.3) written by hand from the standard, independent of the client."""
    t = topic.encode()
    body = len(t).to_bytes(2, "big") + t
    if qos:
        body += mid.to_bytes(2, "big")
    body += varint(len(props)) + props + payload
    return bytes([0x30 | (qos << 1)]) + varint(len(body)) + body


def test_varint_is_the_standards_encoding():
    # MQTT 5, 1.5.5, Table 1-1: the boundaries of 1..4 byte Variable Byte Integers
    table = {
        0: "00",
        127: "7f",
        128: "8001",
        16_383: "ff7f",
        16_384: "808001",
        2_097_151: "ffff7f",
        2_097_152: "80808001",
        268_435_455: "ffffff7f",
    }
    for n, hexa in table.items():
        assert varint(n).hex() == hexa
    with pytest.raises(ValueError, match="268435455"):
        varint(268_435_456)


def _stream(rng):
    packets, expect, acks = [], [], b""
    for k in range(200):
        qos = int(rng.integers(0, 2))
        size = int(rng.choice([10, 60, 127, 128, 300, 20_000]))
        payload = bytes(rng.integers(0, 256, size=size, dtype=np.uint8))
        props = b"" if k % 3 else b"\x01\x01\x23\x00\x05" + b"\x08\x00\x03abc"  # format, alias..
        mid = 1 + k
        packets.append(publish_packet(f"line/u{k}/T2", payload, qos, mid, props))
        expect.append((f"line/u{k}/T2".encode(), payload))
        if qos:
            acks += b"\x40\x02" + mid.to_bytes(2, "big")
        if k % 50 == 7:
            packets.append(b"\xd0\x00")  # a PINGRESP between them
    packets.append(publish_packet("big", b"x" * (1024 * 1024), 1, 999))  # 4-byte length
    expect.append((b"big", b"x" * (1024 * 1024)))
    acks += b"\x40\x02" + (999).to_bytes(2, "big")
    return b"".join(packets), expect, acks


@pytest.mark.parametrize("chunks", ["whole", "bytes", "random"])
def test_packets_are_cut_the_same_whatever_the_reads(chunks):
    rng = np.random.default_rng(7)
    data, expect, want_acks = _stream(rng)
    p = Packets()
    pubs, acks, others = [], b"", []
    if chunks == "whole":
        pieces = [data]
    elif chunks == "bytes":
        pieces = [data[i : i + 1] for i in range(0, 200_000)] + [data[200_000:]]
    else:
        cuts = np.sort(rng.integers(0, len(data), size=500))
        pieces = [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)], strict=True)]
    for piece in pieces:
        a, b, c = p.feed(piece)
        pubs += a
        acks += b
        others += c
    assert pubs == expect
    assert acks == want_acks
    assert [o[0] for o in others] == [13] * 4
    assert p.buf == bytearray()


def test_the_dup_flag_is_reported_by_position_whatever_the_reads():
    # MQTT 5, 3.3.1.1: DUP is bit 3 of the fixed header; the broker sets it on a QoS 1
    # message it sends again (a session resumed after a crash of the monitor)
    rng = np.random.default_rng(11)
    packets, want = [], []
    for k in range(300):
        pk = publish_packet(f"p/u{k % 9}/T1", b'{"ts": 1.5, "value": 2.5}', 1, 1 + k)
        if rng.random() < 0.3:
            pk = bytes([pk[0] | 0x08]) + pk[1:]
            want.append(k)
        packets.append(pk)
    data = b"".join(packets)
    for cut in (len(data), 1, 97):
        p, got, n = Packets(), [], 0
        for a in range(0, len(data), cut):
            pubs, _acks, _others = p.feed(data[a : a + cut])
            got += [n + j for j in p.dups]
            n += len(pubs)
        assert n == 300
        assert got == want


def test_a_qos_2_publish_or_a_malformed_length_is_a_protocol_error():
    with pytest.raises(MqttProtocolError, match="QoS 2"):
        Packets().feed(publish_packet("a", b"1", 2, 5))
    with pytest.raises(MqttProtocolError, match="Variable Byte Integer"):
        Packets().feed(b"\x30\xff\xff\xff\xff\x01")
    with pytest.raises(MqttProtocolError, match="runs past"):
        Packets().feed(b"\x32\x03\x00\x09a")  # topic length 9 in a 3-byte packet


# ---------------------------------------------------------------------- a real broker
needs_broker = pytest.mark.skipif(
    mosquitto_binary() is None and os.environ.get("CI") != "true",
    reason="mosquitto not installed (make sysdeps installs it)",
)


def _paho_publisher(port: int):
    import paho.mqtt.client as mqtt

    c = mqtt.Client(
        callback_api_version=mqtt.CallbackAPIVersion.VERSION2,
        client_id="test-lean-publisher",
        protocol=mqtt.MQTTv5,
    )
    c.max_queued_messages_set(0)
    c.connect("127.0.0.1", port, keepalive=10, clean_start=True)
    c.loop_start()
    return c


class Received:
    def __init__(self):
        self.pairs: list[tuple[bytes, bytes]] = []
        self.dup: list[bool] = []  # each message's DUP flag
        self.lock = threading.Lock()

    def __call__(self, pairs, arrival, dups):
        with self.lock:
            again = set(dups)
            self.dup += [j in again for j in range(len(pairs))]
            self.pairs += pairs

    def wait(self, n: int, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if len(self.pairs) >= n:
                    return
            time.sleep(0.02)
        raise AssertionError(f"{len(self.pairs)} of {n} messages received in {timeout} s")


@needs_broker
def test_persistent_session_keeps_what_was_published_while_away(tmp_path):
    broker = Mosquitto(tmp_path / "broker").start()
    got = Received()
    sub = MqttSubscriber(
        "127.0.0.1", broker.port, client_id="test-lean", topic_filter="t/#", qos=1,
        on_messages=got, keepalive=1, min_delay=0.2,
    )  # fmt: skip
    pub = _paho_publisher(broker.port)
    try:
        sub.start()
        assert sub.subscribed.wait(60), "no SUBACK"
        infos = [pub.publish(f"t/{i % 7}", b"%d" % i, qos=1) for i in range(3000)]
        got.wait(3000)
        time.sleep(2.5)  # > 2 keep-alive times of silence: PINGREQs keep the connection
        assert sub.connected.is_set()
        sub.stop()
        assert not sub.connected.is_set()
        infos += [pub.publish("t/late", b"%d" % i, qos=1) for i in range(3000, 3500)]
        for info in infos:
            info.wait_for_publish(timeout=60)
        sub = MqttSubscriber(
            "127.0.0.1", broker.port, client_id="test-lean", topic_filter="t/#", qos=1,
            on_messages=got, min_delay=0.2,
        )  # fmt: skip
        sub.start()  # the same client id: the broker kept the session and its messages
        got.wait(3500)
    finally:
        sub.stop()
        pub.loop_stop()
        pub.disconnect()
        broker.stop()
    assert [int(p) for _, p in got.pairs] == list(range(3500))
    assert got.pairs[-1][0] == b"t/late"


@needs_broker
def test_what_was_not_acknowledged_comes_again_with_the_dup_flag(tmp_path):
    # acknowledgements after the commit (ack_later): a subscriber that goes away before
    # releasing gets the messages again in its resumed session, flagged DUP by the broker
    broker = Mosquitto(tmp_path / "broker").start()
    got = Received()
    kw = dict(client_id="test-lean-dup", topic_filter="t/#", qos=1, min_delay=0.2, ack_later=True)
    sub = MqttSubscriber("127.0.0.1", broker.port, on_messages=got, **kw)
    pub = _paho_publisher(broker.port)
    try:
        sub.start()
        assert sub.subscribed.wait(60), "no SUBACK"
        for info in [pub.publish("t/a", b"%d" % i, qos=1) for i in range(200)]:
            info.wait_for_publish(timeout=60)
        got.wait(200)
        sub.stop()  # nothing released: the broker keeps the 200 in flight for the session
        sub = MqttSubscriber("127.0.0.1", broker.port, on_messages=got, **kw)
        sub.start()
        got.wait(400)
        sub.release(sub.batch)
    finally:
        sub.stop()
        pub.loop_stop()
        pub.disconnect()
        broker.stop()
    assert [int(p) for _, p in got.pairs] == list(range(200)) * 2
    assert got.dup == [False] * 200 + [True] * 200


@needs_broker
def test_a_broker_restart_reconnects_and_resubscribes(tmp_path):
    broker = Mosquitto(tmp_path / "broker").start()
    got = Received()
    lost = []
    sub = MqttSubscriber(
        "127.0.0.1", broker.port, client_id="test-lean-r", topic_filter="t/#", qos=1,
        on_messages=got, on_disconnect=lost.append, min_delay=0.2, max_delay=0.5,
    )  # fmt: skip
    try:
        sub.start()
        assert sub.subscribed.wait(60)
        broker.stop()
        deadline = time.monotonic() + 60
        while sub.connected.is_set() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not sub.connected.is_set() and lost
        broker.start()
        assert sub.subscribed.wait(60), "no new subscription after the broker came back"
        pub = _paho_publisher(broker.port)
        try:
            pub.publish("t/x", b"after", qos=1).wait_for_publish(timeout=60)
            got.wait(1)
        finally:
            pub.loop_stop()
            pub.disconnect()
    finally:
        sub.stop()
        broker.stop()
    assert got.pairs == [(b"t/x", b"after")]
