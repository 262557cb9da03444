"""A lean MQTT 5 subscriber: one topic filter, QoS 0/1, a persistent session, reconnecting.

Why not paho-mqtt here: paho handles each packet in Python with several system calls (a
``select``, one ``recv`` for the first byte, one per length byte, one for the rest, a wake-up
byte and a ``send`` per PUBACK) and builds a message object per packet; with five QoS 1
messages per subsystem sample that was most of the monitor's CPU (docs/live.md, *Speed*).
This client reads whatever the socket holds in one ``recv``, cuts every complete packet out of
the buffer, hands the batch of ``(topic, payload)`` pairs to one callback, and acknowledges the
batch's QoS 1 messages with one ``send`` after the callback returned (as paho does, after
``on_message``), or, with ``ack_later``, once the monitor says the batch is stored
(:meth:`MqttSubscriber.release`; 4.9 flow control: unacknowledged messages stay in flight up to
the Receive Maximum, and a session resumed after a lost connection gets them again).  Runs of
the usual packet (a small QoS 1 PUBLISH without properties) are cut by a compiled scan
(:func:`_scan_usual`), everything else by the general reading in Python.
paho-mqtt is still what the benchmark and the tests publish with.

What it speaks (OASIS MQTT Version 5.0, 2019; section numbers of that standard):

* CONNECT (3.1) with a fixed client id, Clean Start 0 and a Session Expiry Interval of
  0xFFFFFFFF (the session never expires), so the broker keeps the subscription and queues QoS 1
  messages while the monitor or the broker is away; a Receive Maximum of 65,535; optional
  user name and password;
* CONNACK (3.2): a reason code >= 0x80 refuses the connection; a Server Keep Alive replaces
  ours;
* SUBSCRIBE (3.8) to one filter with maximum QoS ``qos``, made again after every
  (re)connection (a broker without persistence forgets sessions); SUBACK (3.9) reason codes
  >= 0x80 are a refusal;
* PUBLISH (3.3) QoS 0 and 1, any size, split across reads or not; PUBACK (3.4) in its short
  form (packet id only: reason Success); QoS 2 cannot arrive, since the subscription asks for
  at most QoS 1 (3.8.3.1) -- a broker that sends it anyway breaks the protocol and the
  connection is dropped; no Topic Alias Maximum is sent, so the broker never uses aliases;
* PINGREQ / PINGRESP (3.12, 3.13) when nothing was sent for the keep-alive time; no packet
  from the broker for 1.5 keep-alive times after a PINGREQ is a lost connection (3.1.2.10);
* DISCONNECT (3.14) from the broker (its reason is logged) and ours on stop (reason 0x00:
  the session is kept).

A lost connection is retried after ``min_delay`` seconds, doubling up to ``max_delay``,
reset by a successful connection.
"""

from __future__ import annotations

import logging
import select
import socket
import threading
import time
from collections.abc import Callable

import numpy as np
from numba import njit

__all__ = [
    "MqttProtocolError",
    "MqttSubscriber",
    "Packets",
    "connect_packet",
    "publish_packet",
    "varint",
]

log = logging.getLogger("arxfdi.live")

#: Linux's TCP_QUICKACK (``None`` elsewhere): see :meth:`MqttSubscriber._session`.
QUICKACK = getattr(socket, "TCP_QUICKACK", None)

#: Control packet types (first 4 bits of the fixed header, 2.1.2).
CONNACK, PUBLISH, PUBACK, PUBREC, PUBREL, PUBCOMP = 2, 3, 4, 5, 6, 7
SUBACK, UNSUBACK, PINGRESP, DISCONNECT, AUTH = 9, 11, 13, 14, 15
PINGREQ_PACKET = b"\xc0\x00"
DISCONNECT_PACKET = b"\xe0\x00"  # reason 0x00, Normal disconnection: the session is kept
#: How many bytes one ``recv`` asks for.
READ_SIZE = 256 * 1024

# Property identifier -> its type (2.2.2.2): which bytes to skip when reading properties.
_BYTE, _TWO, _FOUR, _VARINT, _UTF8, _BINARY, _PAIR = range(7)
_PROPERTY_TYPES = {
    0x01: _BYTE, 0x02: _FOUR, 0x03: _UTF8, 0x08: _UTF8, 0x09: _BINARY, 0x0B: _VARINT,
    0x11: _FOUR, 0x12: _UTF8, 0x13: _TWO, 0x15: _UTF8, 0x16: _BINARY, 0x17: _BYTE,
    0x18: _FOUR, 0x19: _BYTE, 0x1A: _UTF8, 0x1C: _UTF8, 0x1F: _UTF8, 0x21: _TWO,
    0x22: _TWO, 0x23: _TWO, 0x24: _BYTE, 0x25: _BYTE, 0x26: _PAIR, 0x27: _FOUR,
    0x28: _BYTE, 0x29: _BYTE, 0x2A: _BYTE,
}  # fmt: skip
_SERVER_KEEP_ALIVE = 0x13
_REASON_STRING = 0x1F


class MqttProtocolError(ConnectionError):
    """The broker sent something this client cannot accept; the connection is dropped."""


def varint(n: int) -> bytes:
    """The Variable Byte Integer of ``n`` (1.5.5): 7 bits per byte, least significant first."""
    if not 0 <= n <= 268_435_455:
        raise ValueError(f"{n} cannot be an MQTT Variable Byte Integer (0 .. 268435455)")
    out = bytearray()
    while True:
        n, byte = divmod(n, 128)
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _utf8(s: str) -> bytes:
    b = s.encode("utf-8")
    return len(b).to_bytes(2, "big") + b


def _read_varint(buf: bytes | bytearray, i: int, end: int) -> tuple[int, int]:
    """``(value, next position)`` of the Variable Byte Integer at ``buf[i]``; ``(-1, i)`` when
    the buffer ends first (before ``end``)."""
    value, mult = 0, 1
    for _ in range(4):
        if i >= end:
            return -1, i
        b = buf[i]
        i += 1
        value += (b & 0x7F) * mult
        if b < 0x80:
            return value, i
        mult *= 128
    raise MqttProtocolError("malformed Variable Byte Integer (more than 4 bytes)")


def _properties(buf: bytes, i: int) -> tuple[dict[int, object], int]:
    """The properties at ``buf[i]`` (2.2.2) as ``{identifier: value}``; the next position."""
    n, i = _read_varint(buf, i, len(buf))
    if n < 0 or i + n > len(buf):
        raise MqttProtocolError("properties run past the end of the packet")
    end, out = i + n, {}
    while i < end:
        pid = buf[i]
        kind = _PROPERTY_TYPES.get(pid)
        i += 1
        if kind == _BYTE:
            value, i = buf[i], i + 1
        elif kind == _TWO:
            value, i = int.from_bytes(buf[i : i + 2], "big"), i + 2
        elif kind == _FOUR:
            value, i = int.from_bytes(buf[i : i + 4], "big"), i + 4
        elif kind == _VARINT:
            value, i = _read_varint(buf, i, end)
        elif kind in (_UTF8, _BINARY):
            ln = int.from_bytes(buf[i : i + 2], "big")
            raw = bytes(buf[i + 2 : i + 2 + ln])
            value, i = (raw.decode("utf-8", "replace") if kind == _UTF8 else raw), i + 2 + ln
        elif kind == _PAIR:
            parts = []
            for _ in range(2):
                ln = int.from_bytes(buf[i : i + 2], "big")
                parts.append(bytes(buf[i + 2 : i + 2 + ln]).decode("utf-8", "replace"))
                i += 2 + ln
            value = tuple(parts)
        else:
            raise MqttProtocolError(f"unknown property identifier 0x{pid:02x}")
        out[pid] = value
    if i != end:
        raise MqttProtocolError("properties run past their length")
    return out, end


def connect_packet(
    client_id: str,
    keepalive: int,
    username: str | None = None,
    password: str | None = None,
    *,
    clean_start: bool = False,
) -> bytes:
    """CONNECT (3.1): by default Clean Start 0 and a Session Expiry Interval of 0xFFFFFFFF
    (the session never expires); ``clean_start``: a new session that ends with the connection."""
    flags = (0x80 if username is not None else 0) | (0x40 if password is not None else 0)
    flags |= 0x02 if clean_start else 0
    props = b"" if clean_start else b"\x11\xff\xff\xff\xff"
    # Receive Maximum (3.1.2.11.3) 65,535, said explicitly: absent, the protocol's default is
    # the same, but Mosquitto then applies its max_inflight_messages (default 20), which would
    # stall a monitor that acknowledges after its commit
    props += b"\x21\xff\xff"
    var = _utf8("MQTT") + b"\x05" + bytes([flags]) + keepalive.to_bytes(2, "big")
    var += varint(len(props)) + props
    payload = _utf8(client_id)
    if username is not None:
        payload += _utf8(username)
    if password is not None:
        payload += _utf8(password)
    body = var + payload
    return b"\x10" + varint(len(body)) + body


def publish_packet(topic: bytes, payload: bytes, qos: int = 0, packet_id: int = 0) -> bytes:
    """PUBLISH (3.3) of ``payload`` on ``topic`` (no properties); ``packet_id`` for QoS 1."""
    body = len(topic).to_bytes(2, "big") + topic
    if qos:
        body += packet_id.to_bytes(2, "big")
    body += b"\x00" + payload
    return bytes([0x30 | (qos << 1)]) + varint(len(body)) + body


def subscribe_packet(packet_id: int, topic_filter: str, qos: int) -> bytes:
    """SUBSCRIBE (3.8) to one filter with maximum QoS ``qos``, retained messages sent."""
    body = packet_id.to_bytes(2, "big") + b"\x00" + _utf8(topic_filter) + bytes([qos])
    return b"\x82" + varint(len(body)) + body


@njit(cache=True, nogil=True)
def _scan_usual(buf, pos, spans, acks):  # pragma: no cover - compiled
    """The run of *usual* packets from ``buf[pos]``: complete QoS 1 PUBLISH packets without
    DUP or RETAIN, a one-byte Remaining Length (under 128 bytes) and no properties (3.3).
    ``spans[c]`` gets packet ``c``'s topic start and end and payload start and end,
    ``acks[4c : 4c + 4]`` its PUBACK (3.4, short form); stops at the first other packet, an
    incomplete one or a full ``spans``.  Returns ``(count, position after the run)``."""
    n = buf.shape[0]
    c = 0
    while n - pos >= 2 and c < spans.shape[0]:
        b1 = buf[pos + 1]
        end = pos + 2 + b1
        if buf[pos] != 0x32 or b1 < 2 or b1 >= 0x80 or end > n:
            break
        j = pos + 4 + ((np.int64(buf[pos + 2]) << 8) | buf[pos + 3])
        if j + 3 > end or buf[j + 2] != 0:
            break
        spans[c, 0] = pos + 4
        spans[c, 1] = j
        spans[c, 2] = j + 3
        spans[c, 3] = end
        acks[4 * c] = 0x40
        acks[4 * c + 1] = 0x02
        acks[4 * c + 2] = buf[j]
        acks[4 * c + 3] = buf[j + 1]
        c += 1
        pos = end
    return c, pos


def warm_up() -> None:
    """Compile (or load from numba's cache) the packet scanner before the first read."""
    Packets().feed(publish_packet(b"t", b"{}", 1, 1))


class Packets:
    """Cuts complete control packets out of a stream of bytes read in arbitrary pieces.

    :meth:`feed` appends what was read and returns ``(publishes, acks, others)``:
    ``publishes`` the ``(topic bytes, payload bytes)`` of every complete PUBLISH, ``acks`` the
    PUBACK packets owed for the QoS 1 ones (one ``bytes``), ``others`` the ``(type, flags,
    body)`` of the other packets.  An incomplete packet stays buffered for the next read.
    After each :meth:`feed`, ``dups`` lists the positions in ``publishes`` of the packets with
    the DUP flag (3.3.1.1: the broker sends them again, as after a reconnection); the
    compiled scan takes none of them, so they are found by the general reading.
    """

    def __init__(self) -> None:
        self.buf = bytearray()  # the start of a packet still incomplete
        self._need = 0  # bytes it needs in all, when its header says (else 0)
        self.dups: list[int] = []

    def take_first(self, data: bytes) -> tuple[int, int, bytes] | None:
        """Append ``data``; the ``(type, flags, body)`` of the first packet if it is complete
        (taken out of the buffer), else None."""
        buf = self.buf
        buf += data
        if len(buf) < 2:
            return None
        rl, i = _read_varint(buf, 1, len(buf))
        if rl < 0 or i + rl > len(buf):
            return None
        out = (buf[0] >> 4, buf[0] & 0x0F, bytes(buf[i : i + rl]))
        del buf[: i + rl]
        return out

    def feed(self, data: bytes) -> tuple[list[tuple[bytes, bytes]], bytes, list[tuple]]:
        dups: list[int] = []
        self.dups = dups
        if self.buf:
            self.buf += data
            if len(self.buf) < self._need:  # a large packet arriving in pieces
                return [], b"", []
            buf = bytes(self.buf)
        else:
            buf = bytes(data)
        n = len(buf)
        pos = 0
        pubs: list[tuple[bytes, bytes]] = []
        acks = bytearray()
        others: list[tuple] = []
        view = spans = ack_buf = None
        while n - pos >= 2:
            b0 = buf[pos]
            b1 = buf[pos + 1]
            if b0 == 0x32 and b1 < 0x80:  # a run of usual packets, cut by the compiled scan
                if view is None:
                    view = np.frombuffer(buf, dtype=np.uint8)
                    spans = np.empty(((n - pos) // 7 + 1, 4), dtype=np.int64)
                    ack_buf = np.empty(4 * spans.shape[0], dtype=np.uint8)
                c, after = _scan_usual(view, pos, spans, ack_buf)
                if c:
                    pubs += [(buf[a:b], buf[p:e]) for a, b, p, e in spans[:c].tolist()]
                    acks += ack_buf[: 4 * c].tobytes()
                    pos = int(after)
                    continue  # anything else: the general reading below, with its checks
            if b1 < 0x80:  # remaining length in one byte: every small PUBLISH
                rl, i = b1, pos + 2
            else:
                rl, i = _read_varint(buf, pos + 1, n)
                if rl < 0:
                    self._need = 0
                    break
            end = i + rl
            if end > n:
                self._need = end - pos
                break
            if b0 >> 4 == PUBLISH:
                # topic (2-byte length + UTF-8), packet id if QoS > 0, properties, payload
                qos = (b0 >> 1) & 3
                if qos > 1:
                    raise MqttProtocolError(f"PUBLISH with QoS {qos} on a QoS <= 1 subscription")
                j = i + 2 + ((buf[i] << 8) | buf[i + 1]) if rl >= 2 else end + 1
                topic = buf[i + 2 : j]
                if qos:
                    acks += b"\x40\x02"
                    acks += buf[j : j + 2]
                    j += 2
                if j >= end:
                    raise MqttProtocolError("PUBLISH header runs past the packet")
                plen = buf[j]
                if plen < 0x80:
                    j += 1 + plen
                else:
                    plen, j = _read_varint(buf, j, end)
                    j += plen
                if j > end or plen < 0:
                    raise MqttProtocolError("PUBLISH header runs past the packet")
                if b0 & 0x08:  # DUP
                    dups.append(len(pubs))
                pubs.append((topic, buf[j:end]))
            else:
                others.append((b0 >> 4, b0 & 0x0F, buf[i:end]))
            pos = end
        else:
            self._need = 0
        self.buf = bytearray(buf[pos:]) if pos < n else bytearray()
        return pubs, bytes(acks), others


class MqttSubscriber:
    """Subscribe to ``topic_filter`` on ``host:port`` in a thread of its own (module docstring).

    ``on_messages(pairs, arrival, dups)`` gets every batch of ``(topic bytes, payload bytes)``
    read at once (``arrival`` its ``time.time()``, ``dups`` the positions of the messages with
    the DUP flag, :attr:`Packets.dups`; :attr:`batch` its number, counted from 1); it runs in
    the client's thread and the batch is acknowledged when it returns, or, with
    ``ack_later``, when :meth:`release` is called with that number or a larger one (MQTT 5,
    4.9: the broker sends up to the Receive Maximum, 65,535 when the CONNECT does not say,
    unacknowledged; the acknowledgements owed on a connection that is lost are dropped, since
    the broker delivers those messages again on the next).  ``on_connect(session_present)``
    and ``on_disconnect(why)`` are called on each connection and loss.  ``subscribed`` is set
    once the broker granted the subscription of the current connection, ``connected`` while
    connected.
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        client_id: str,
        topic_filter: str,
        qos: int = 1,
        on_messages: Callable[[list[tuple[bytes, bytes]], float, list[int]], None],
        on_connect: Callable[[bool], None] | None = None,
        on_disconnect: Callable[[str], None] | None = None,
        keepalive: int = 10,
        username: str | None = None,
        password: str | None = None,
        min_delay: float = 1.0,
        max_delay: float = 10.0,
        ack_later: bool = False,
    ):
        if qos not in (0, 1):
            raise ValueError(f"qos {qos!r}: allowed 0 or 1")
        self.host, self.port = host, port
        self.client_id = client_id
        self.topic_filter = topic_filter
        self.qos = qos
        self.on_messages = on_messages
        self.on_connect = on_connect
        self.on_disconnect = on_disconnect
        self.keepalive = int(keepalive)
        self.username, self.password = username, password
        self.min_delay, self.max_delay = float(min_delay), float(max_delay)
        self.connected = threading.Event()
        self.subscribed = threading.Event()
        self._stop = threading.Event()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self.ack_later = bool(ack_later)
        self.batch = 0  # the number of the batch on_messages is handling
        self._owed: list[tuple[int, bytes]] = []  # (batch, its PUBACKs) not sent yet
        self._lock = threading.Lock()  # _owed and _sock
        self._send_lock = threading.Lock()  # one writer on the socket at a time

    # ------------------------------------------------------------------ control
    def start(self) -> None:
        warm_up()  # the first read does not wait for a compilation
        self._thread = threading.Thread(target=self._run, name="arxfdi-mqtt", daemon=True)
        self._thread.start()

    def release(self, batch: int) -> None:
        """Send the acknowledgements owed for batches up to ``batch`` (``ack_later``): called
        once their values are stored, from any thread."""
        with self._lock:
            sock, owed = self._sock, self._owed
            done = [acks for b, acks in owed if b <= batch]
            if not done:
                return
            self._owed = [(b, acks) for b, acks in owed if b > batch]
        if sock is None:
            return
        try:
            self._send(sock, b"".join(done))
        except OSError as exc:  # the reader thread sees the broken connection too
            log.warning("mqtt: acknowledgements not sent: %s", exc)

    def _send(self, sock: socket.socket, data: bytes) -> None:
        with self._send_lock:
            _sendall(sock, data, self._stop)

    def stop(self, timeout: float = 10.0) -> None:
        """Send DISCONNECT (the session stays), close the socket, join the thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    # ------------------------------------------------------------------ thread
    def _run(self) -> None:
        delay = self.min_delay
        while not self._stop.is_set():
            why = None
            try:
                sock = socket.create_connection((self.host, self.port), timeout=10.0)
            except OSError as exc:
                log.warning("mqtt: cannot connect to %s:%s: %s", self.host, self.port, exc)
            else:
                try:
                    self._session(sock)
                    delay = self.min_delay
                except (OSError, MqttProtocolError) as exc:
                    why = str(exc) or type(exc).__name__
                except Exception as exc:  # a bug in a callback: reconnect, never stop
                    log.exception("mqtt: error while handling messages")
                    why = f"error while handling messages: {exc!r}"
                finally:
                    with self._lock:  # the next connection's broker delivers those again
                        self._sock, self._owed = None, []
                    if self.connected.is_set():
                        delay = self.min_delay
                    self.connected.clear()
                    self.subscribed.clear()
                    try:
                        sock.close()
                    except OSError:
                        pass
                if why is not None and self.on_disconnect is not None:
                    self.on_disconnect(why)
            if self._stop.wait(delay):
                break
            delay = min(2 * delay, self.max_delay)

    def _session(self, sock: socket.socket) -> None:
        """One connection: CONNECT, SUBSCRIBE, then read until stopped or lost."""
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(10.0)
        sock.sendall(connect_packet(self.client_id, self.keepalive, self.username, self.password))
        packets = Packets()
        connack = None
        while connack is None:  # CONNACK is the broker's first packet (3.2)
            data = sock.recv(READ_SIZE)
            if not data:
                raise ConnectionError("connection closed by the broker before CONNACK")
            connack = packets.take_first(data)
        ptype, _flags, body = connack
        if ptype != CONNACK or len(body) < 2:
            raise MqttProtocolError(f"the broker's first packet is of type {ptype}, not CONNACK")
        session_present, reason = bool(body[0] & 1), body[1]
        props = _properties(body, 2)[0] if len(body) > 2 else {}
        if reason >= 0x80:
            text = props.get(_REASON_STRING, _CONNACK_REASONS.get(reason, ""))
            raise ConnectionError(f"connection refused: reason 0x{reason:02x} {text}".rstrip())
        keepalive = int(props.get(_SERVER_KEEP_ALIVE, self.keepalive))
        sock.sendall(subscribe_packet(1, self.topic_filter, self.qos))
        sock.setblocking(False)
        with self._lock:  # what a lost connection owed, the broker delivers again
            self._sock, self._owed = sock, []
        self.connected.set()
        log.info(
            "mqtt: connected to %s:%s (session present: %s), subscribing to %s",
            self.host, self.port, session_present, self.topic_filter,
        )  # fmt: skip
        if self.on_connect is not None:
            self.on_connect(session_present)
        last_sent = time.monotonic()
        ping_sent = None
        data = b""  # what came with CONNACK is in the buffer already
        while True:
            if data is not None:
                pubs, acks, others = packets.feed(data)
                if self._handle(sock, pubs, acks, others, packets.dups):
                    last_sent = time.monotonic()
                data = None
            if self._stop.is_set():
                with self._lock:
                    self._sock = None
                try:
                    with self._send_lock:
                        sock.setblocking(True)
                        sock.settimeout(2.0)
                        sock.sendall(DISCONNECT_PACKET)
                except OSError:
                    pass
                return
            now = time.monotonic()
            if keepalive and ping_sent is None and now - last_sent >= keepalive:
                self._send(sock, PINGREQ_PACKET)
                last_sent = ping_sent = now
            if ping_sent is not None and now - ping_sent > 1.5 * keepalive:
                raise ConnectionError(f"no answer from the broker for {1.5 * keepalive:g} s")
            readable, _, _ = select.select([sock], [], [], 0.25)
            if not readable:
                continue
            try:
                data = sock.recv(READ_SIZE)
                if QUICKACK is not None and self.ack_later:
                    # the PUBACKs wait for the commit, so nothing carries the TCP ACK back:
                    # a delayed ACK (40 ms on Linux) would hold the broker's next packets
                    # behind Nagle's algorithm; quick-ACK mode is reset by the kernel, so
                    # it is set again after every read
                    sock.setsockopt(socket.IPPROTO_TCP, QUICKACK, 1)
            except BlockingIOError:
                data = None
                continue
            if not data:
                raise ConnectionError("connection closed by the broker")
            ping_sent = None  # any packet from the broker shows the connection is alive

    def _handle(
        self, sock: socket.socket, pubs: list, acks: bytes, others: list, dups: list[int]
    ) -> bool:
        """Deliver a batch, then acknowledge it; the other packets.  True if anything was sent."""
        if pubs:
            self.batch += 1
            self.on_messages(pubs, time.time(), dups)
            if self._stop.is_set():  # the batch may not have reached the monitor: not
                return False  # acknowledged, the persistent session delivers it again
        sent = False
        if acks and self.ack_later:
            with self._lock:
                self._owed.append((self.batch, acks))
        elif acks:
            self._send(sock, acks)
            sent = True
        for ptype, _flags, body in others:
            if ptype == SUBACK:
                codes = body[_properties(body, 2)[1] :] if len(body) > 2 else b""
                if not codes or codes[0] >= 0x80:
                    code = codes[0] if codes else -1
                    raise MqttProtocolError(
                        f"subscription to {self.topic_filter!r} refused (reason 0x{code:02x})"
                    )
                self.subscribed.set()
            elif ptype == PINGRESP:
                pass
            elif ptype == DISCONNECT:
                reason = body[0] if body else 0
                props, _ = _properties(body, 1) if len(body) > 1 else ({}, 1)
                raise ConnectionError(
                    f"disconnected by the broker: reason 0x{reason:02x} "
                    f"{props.get(_REASON_STRING, '')}".rstrip()
                )
            else:
                raise MqttProtocolError(f"unexpected control packet of type {ptype}")
        return sent


def _sendall(sock: socket.socket, data: bytes, stop: threading.Event, wait: float = 30.0) -> None:
    """``sendall`` on a non-blocking socket: wait (up to ``wait`` seconds, or until ``stop``)
    until the broker takes the rest."""
    view = memoryview(data)
    deadline = time.monotonic() + wait
    while view:
        try:
            n = sock.send(view)
        except BlockingIOError:
            if stop.is_set() or time.monotonic() > deadline:
                raise ConnectionError(f"the broker took no data for {wait:g} s") from None
            select.select([], [sock], [], 0.25)
            continue
        view = view[n:]


#: CONNACK reason codes >= 0x80 (3.2.2.2) that a user can act on.
_CONNACK_REASONS = {
    0x80: "Unspecified error",
    0x84: "Unsupported Protocol Version",
    0x85: "Client Identifier not valid",
    0x86: "Bad User Name or Password",
    0x87: "Not authorized",
    0x88: "Server unavailable",
    0x89: "Server busy",
    0x8A: "Banned",
    0x8C: "Bad authentication method",
    0x95: "Packet too large",
    0x97: "Quota exceeded",
    0x9F: "Connection rate exceeded",
}
