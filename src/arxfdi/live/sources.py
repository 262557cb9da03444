"""Sources: messages in, ``(signal, ts, value)`` out.  No numerics here.

Every source runs in a thread of its own and puts items on the monitor's queue:

* ``("v", key, ts, value, arrival)``: a value of signal ``key`` at source time ``ts`` (seconds
  since the epoch), ``value`` a float, NaN for a missing or bad value (``null``, quality
  ``"bad"``, a bad OPC UA StatusCode, a non-finite or out-of-range number);
* ``("vr", key, ts, value, arrival)``: a ``"v"`` the source delivers again (an MQTT message
  with the DUP flag, 3.3.1.1: the broker resends what was not acknowledged); counted
  ``redelivered`` instead of late or duplicate when its slot is stored already;
* ``("vi", key, ts, value, arrival)``: the value an OPC UA monitored item reports when it is
  created (the server's current value, possibly old): used like ``"v"`` once the unit has a
  grid, skipped before (it must not anchor the grid at a stale time);
* ``("bad", topic, reason, payload, arrival)``: an input that could not be used (counted and
  logged; the monitor never stops for it);
* ``("gap", start, end, reason)``: the source was disconnected from ``start`` to ``end``;
* ``("count", name, n)``: a counter (reconnects, values without a source timestamp);
* ``("eof",)``: a replayed file is exhausted;
* ``("many", items)``: several of the above at once, in order (one queue operation for a whole
  batch of messages or a replayed row);
* ``("vals", arrival, keys, times, values)``: many ``"v"`` items of one arrival time as three
  parallel lists (the lean MQTT source's batch of valid messages: no tuple per message).

:class:`ReplaySource` plays a CSV/Parquet file; :class:`PahoMqttSource` (paho-mqtt 2.x, the
default) and :class:`MqttSource` (arxfdi's lean MQTT 5 subscriber, :mod:`arxfdi.live.mqtt`,
``[live] mqtt_client = "lean"``: about a tenth of paho's CPU per message, docs/live.md) subscribe
with QoS 1 in a persistent session; :class:`OpcUaSource` holds data-change
subscriptions on an OPC UA server (asyncua) and, since asyncua does not reconnect by itself (a
reused client can hang), builds a new client and subscribes again after every failure.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import re
import socket
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import numpy as np

from arxfdi.errors import ConfigError
from arxfdi.live.mqtt import QUICKACK

__all__ = ["MqttSource", "OpcUaSource", "PahoMqttSource", "ReplaySource", "parse_payload"]

log = logging.getLogger("arxfdi.live")

Put = Callable[[tuple], None]

#: Payloads larger than this are rejected unread (bytes).
MAX_PAYLOAD = 64 * 1024
#: A timestamp further than this ahead of the monitor's clock is refused (seconds).
MAX_FUTURE = 3600.0
#: Longest wait between two OPC UA connection attempts (seconds).
MAX_RECONNECT_DELAY = 2.0
#: Values beyond +-MAX_ABS are missing (arxfdi.reference.MAX_ABS_VALUE, docs/data.md).
MAX_ABS = 1e150
#: Most items in one ``("many", items)`` of a source (the queue's bound counts batches).
BATCH = 64
#: Most values in one ``("vals", ...)`` item of the lean MQTT source.
VALUES_BATCH = 1024
#: The usual payload exactly as ``json.dumps`` (or with ``separators=(",", ":")``) writes it,
#: both numbers JSON floats (RFC 8259 section 6 with a fraction or an exponent): the numbers'
#: text, which ``float()`` turns into exactly the floats ``json.loads`` gives (CPython's JSON
#: scanner calls ``float`` on the same text).  Anything else takes the full parse.
_USUAL = re.compile(
    rb'\{"ts": ?(-?(?:0|[1-9][0-9]*)(?:\.[0-9]+(?:[eE][-+]?[0-9]+)?|[eE][-+]?[0-9]+)), ?'
    rb'"value": ?(-?(?:0|[1-9][0-9]*)(?:\.[0-9]+(?:[eE][-+]?[0-9]+)?|[eE][-+]?[0-9]+))\}'
)
#: Payloads up to this length are tried against :data:`_USUAL` first (bytes).
_USUAL_MAX = 160


def _preview(payload: bytes | str, n: int = 120) -> str:
    if isinstance(payload, bytes):
        text = payload[:n].decode("utf-8", errors="replace")
    else:
        text = payload[:n]
    return text + ("..." if len(payload) > n else "")


def parse_payload(payload: bytes, now: float) -> tuple[float | None, float, str | None]:
    """``(ts, value, problem)`` of an MQTT payload ``{"ts": s, "value": x, "quality": q}``.

    ``ts`` is None when the message is unusable (``problem`` says why); otherwise ``value`` is a
    float (NaN for ``null``, quality ``"bad"``, or a bad number, which is also a ``problem``).
    """
    if len(payload) > MAX_PAYLOAD:
        return None, math.nan, f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}"
    try:
        msg = json.loads(payload)
    except (UnicodeDecodeError, ValueError, RecursionError):
        return None, math.nan, "not JSON"
    # the usual message, {"ts": float, "value": float}, valid: the checks below, in short
    if type(msg) is dict and len(msg) == 2:
        ts, value = msg.get("ts"), msg.get("value")
        if (
            type(ts) is float
            and type(value) is float
            and 0.0 <= ts <= now + MAX_FUTURE
            and -MAX_ABS <= value <= MAX_ABS
        ):
            return ts, value, None
    if not isinstance(msg, dict):
        return None, math.nan, f"not a JSON object but {type(msg).__name__}"
    unknown = sorted(set(msg) - {"ts", "value", "quality"})
    if unknown:
        return None, math.nan, f"unknown key(s) {unknown}; allowed: ['quality', 'ts', 'value']"
    ts = msg.get("ts")
    if isinstance(ts, bool) or not isinstance(ts, (int, float)):
        return None, math.nan, f"'ts' must be seconds since the epoch, got {ts!r}"[:200]
    try:
        ts = float(ts)
    except OverflowError:
        return None, math.nan, "'ts' is out of range"
    if not math.isfinite(ts) or ts < 0:
        return None, math.nan, f"'ts' = {ts!r} is not a valid time"
    if ts > now + MAX_FUTURE:
        return None, math.nan, f"'ts' = {ts!r} is more than {MAX_FUTURE:g} s in the future"
    if "value" not in msg:
        return None, math.nan, "missing key 'value'"
    quality = msg.get("quality", "good")
    if quality not in ("good", "bad"):
        return None, math.nan, f"'quality' must be 'good' or 'bad', got {quality!r}"[:200]
    value = msg["value"]
    if value is None or quality == "bad":
        return ts, math.nan, None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return ts, math.nan, f"'value' must be a number or null, got {value!r}"[:200]
    try:
        value = float(value)
    except OverflowError:
        return ts, math.nan, "'value' is out of range"
    if not math.isfinite(value) or abs(value) > MAX_ABS:
        return ts, math.nan, f"'value' = {value!r} is not finite or beyond +-1e150"
    return ts, value, None


# ---------------------------------------------------------------------- replay
class ReplaySource:
    """A CSV/Parquet file played as a live source, ``speed`` times real time (0: at once).

    Each row gives one value per signal at the row's time (column ``time``; without one, row
    ``i`` is at ``i * period``; with ``consecutive`` (``[data] consecutive``: every row is the
    next sample; ``None``: decided from the stamps as for files) at the first row's time plus
    ``i * period``); rows at or before
    ``resume_after`` are skipped.
    """

    def __init__(
        self,
        path: str | Path,
        keys: Sequence[str],
        *,
        time_column: str | None,
        period: float,
        speed: float,
        resume_after: float | None = None,
        consecutive: bool | None = False,
    ):
        from arxfdi.io.data import read_table

        self.path = Path(path)
        frame = read_table(self.path)
        missing = [k for k in keys if k not in frame.columns]
        if missing:
            raise ConfigError(
                f"{self.path}: column(s) {missing} not found; the table has {list(frame.columns)}"
            )
        if time_column is not None:
            if time_column not in frame.columns:
                raise ConfigError(f"{self.path}: time column {time_column!r} not found")
            times = time_seconds(frame[time_column], str(self.path), time_column)
            if consecutive is not False and times.size > 1:
                # rows as samples (docs/data.md, a clock as coarse as the sampling): played on
                # the grid the file policy gives them, t0 + k * period
                from arxfdi.io.timebase import build_timebase

                tb = build_timebase(
                    times, times.size, period=None if consecutive is None else period,
                    jitter=0.25, interpolate=0, max_missing=0, source=str(self.path),
                    consecutive=consecutive,
                )  # fmt: skip
                if tb.row_seconds is not None:
                    times = times[0] + tb.grid_of_row * period
        else:
            times = np.arange(len(frame), dtype=float) * period
        values = []
        for k in keys:
            v = pd_to_float(frame[k])
            values.append(v)
        self.times = times
        self.values = np.column_stack(values) if values else np.empty((len(frame), 0))
        self.keys = list(keys)
        self.speed = speed
        self.resume_after = resume_after
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._clock: tuple[float, float] | None = None  # (wall time, sample time) of the start

    def start(self, put: Put) -> None:
        self._thread = threading.Thread(target=self._run, args=(put,), daemon=True)
        self._thread.start()

    def lag(self, arrival: float, ts: float) -> float | None:
        """The lag of a value of sample time ``ts`` read at wall time ``arrival`` on the
        replay's own clock: the sample time being played at ``arrival``, ``first + (arrival -
        start) * speed`` (``first`` the first row played, at wall time ``start``), minus
        ``ts``: the seconds of the file's time the replay is behind (about 0 when the monitor
        keeps up).  The file's sample times are not the wall clock (a recording of last year
        would show a lag of a year).  None at ``speed = 0``: the file is played as fast as
        possible, so it has no clock."""
        if self.speed <= 0 or self._clock is None:
            return None
        wall0, first = self._clock
        return first + (arrival - wall0) * self.speed - ts

    def _run(self, put: Put) -> None:
        start_wall = time.monotonic()
        first = None
        for i in range(len(self.times)):
            if self._stop.is_set():
                return
            ts = float(self.times[i])
            if self.resume_after is not None and ts <= self.resume_after:
                continue
            if first is None:
                first = ts
                self._clock = (time.time() - (time.monotonic() - start_wall), first)
            if self.speed > 0:
                due = start_wall + (ts - first) / self.speed
                while not self._stop.is_set():
                    wait = due - time.monotonic()
                    if wait <= 0:
                        break
                    self._stop.wait(min(wait, 0.2))
            now = time.time()
            row = self.values[i].tolist()
            put(("many", [("v", key, ts, v, now) for key, v in zip(self.keys, row, strict=True)]))
        put(("eof",))

    def stop(self) -> None:
        self._stop.set()


def time_seconds(col, source: str, name: str) -> np.ndarray:
    """A time column as seconds since the epoch: numbers as they are, date-times parsed (UTC
    unless they name a zone); a cell that is neither is a one-line error."""
    import pandas as pd

    if pd.api.types.is_datetime64_any_dtype(col):
        return col.astype("datetime64[ns]").astype("int64").to_numpy() / 1e9
    num = pd.to_numeric(col, errors="coerce")
    if num.notna().all():
        return num.to_numpy(dtype=float)
    parsed = pd.to_datetime(col, errors="coerce", utc=True, format="mixed")
    if parsed.isna().any():
        row = int(np.flatnonzero(parsed.isna().to_numpy())[0])
        raise ConfigError(f"{source}: row {row}, column {name!r}: {col.iloc[row]!r} is not a time")
    # to nanoseconds first: pandas parses date-time strings at any resolution (us in pandas 3)
    return parsed.astype("datetime64[ns, UTC]").astype("int64").to_numpy() / 1e9


def pd_to_float(col) -> np.ndarray:
    """A column as floats: numbers kept, empty/unparseable cells NaN (missing values)."""
    import pandas as pd

    return pd.to_numeric(col, errors="coerce").to_numpy(dtype=float)


# ---------------------------------------------------------------------- MQTT
def topic_map(template: str, units: Sequence[Any]) -> dict[str, str]:
    """Topic -> signal key for every signal of every unit (``{unit}`` and ``{signal}``)."""
    out = {}
    for u in units:
        for sig, key in zip(u.signals, u.keys, strict=True):
            if "{unit}" in template:
                topic = template.format(unit=u.name, signal=sig)
            else:
                topic = template.format(signal=key)
            out[topic] = key
    return out


def subscription_filter(template: str) -> str:
    """The wildcard filter covering every topic of ``template`` (so unknown topics are seen)."""
    head = template.split("{", 1)[0]
    if "/" in head:
        return head.rsplit("/", 1)[0] + "/#"
    return "#"


def _broker(url: str) -> tuple[str, int, str | None, str | None]:
    """``mqtt://[USER:PASS@]HOST[:PORT]`` -> host, port (default 1883), user name, password."""
    u = urlparse(url)
    if u.scheme != "mqtt" or not u.hostname:
        raise ConfigError(f"[live] url {url!r}: expected mqtt://HOST:PORT")
    return u.hostname, u.port or 1883, u.username, u.password


def _message_items(
    items: list[tuple],
    topic: str,
    key: str | None,
    payload: bytes,
    now: float,
    redelivered: bool = False,
) -> None:
    """Append to ``items`` what one MQTT message of ``topic`` (signal ``key``, ``None`` for a
    topic that names no signal) puts on the monitor's queue: a value, a bad payload, or both;
    ``redelivered``: the message has the DUP flag (a ``"vr"`` value)."""
    if key is None:
        items.append(("bad", topic, "unknown topic", _preview(payload), now))
        items.append(("count", "unknown_topics", 1))
        return
    ts, value, problem = parse_payload(payload, now)
    if problem is not None:
        items.append(("bad", topic, problem, _preview(payload), now))
    if ts is not None:
        items.append(("vr" if redelivered else "v", key, ts, value, now))


class MqttSource:
    """QoS 1 subscription in a persistent session (MQTT 5, :mod:`arxfdi.live.mqtt`).

    The client id is fixed (``[live] client_id``) and connects with Clean Start 0 and a session
    that never expires, so the broker keeps the subscription and queues QoS 1 messages while
    the monitor or the broker is away; the subscription is made again on every connection
    anyway, since a broker without persistence forgets sessions.  A lost connection is retried
    after ``reconnect`` seconds, doubling up to 10 s.  Every batch of messages read at once is
    parsed here and put on the monitor's queue as one ``("many", items)``, at most
    :data:`BATCH` items each; the broker gets the batch's acknowledgements after that, or, with
    ``ack = "commit"`` (``[live] ack``, the default), an ``("ack", batch)`` item follows the
    batch's items and :meth:`release` sends them once the commit holding them is durable.
    """

    def __init__(
        self, url: str, topics: dict[str, str], *, client_id: str, qos: int, reconnect: float,
        template: str, ack: str = "commit",
    ):  # fmt: skip
        from arxfdi.live.mqtt import MqttSubscriber

        self.host, self.port, user, password = _broker(url)
        self.topics = {t.encode("utf-8"): key for t, key in topics.items()}
        self.filter = subscription_filter(template)
        self.qos = qos
        self.client = MqttSubscriber(
            self.host,
            self.port,
            client_id=client_id,
            topic_filter=self.filter,
            qos=qos,
            on_messages=self._on_messages,
            on_connect=self._on_connect,
            on_disconnect=self._on_disconnect,
            username=user,
            password=password,
            min_delay=reconnect,
            max_delay=max(10.0, reconnect),
            ack_later=ack == "commit" and qos == 1,
        )
        self.ack_later = self.client.ack_later
        self.connected = self.client.connected
        self.subscribed = self.client.subscribed  # the broker granted the subscription
        self._down_since: float | None = None
        self._put: Put | None = None

    def start(self, put: Put) -> None:
        self._put = put
        self.client.start()

    def _on_connect(self, session_present: bool) -> None:
        if self._down_since is not None:
            self._put(("count", "reconnects", 1))
            self._down_since = None

    def _on_disconnect(self, why: str) -> None:
        if self._down_since is None:
            self._down_since = time.time()
        log.warning("mqtt: disconnected from %s:%s (%s)", self.host, self.port, why)

    def _on_messages(
        self, pairs: list[tuple[bytes, bytes]], now: float, redelivered: Sequence[int] = ()
    ) -> None:
        """Put a batch of messages on the queue: the valid usual payloads (:data:`_USUAL`) as
        ``("vals", ...)`` items of up to :data:`VALUES_BATCH` values, everything else through
        :func:`parse_payload` (the full checks) in between, the order kept.  ``redelivered``:
        the positions in ``pairs`` of messages with the DUP flag; a batch with any (after a
        reconnection) goes message by message through the full checks, those as ``"vr"``."""
        if redelivered:
            again = set(redelivered)
            for a in range(0, len(pairs), BATCH):
                out: list[tuple] = []
                for j in range(a, min(a + BATCH, len(pairs))):
                    topic, payload = pairs[j]
                    _message_items(
                        out, topic.decode("utf-8", errors="replace"), self.topics.get(topic),
                        payload, now, j in again,
                    )  # fmt: skip
                self._put(("many", out))
            if self.ack_later:
                self._put(("ack", self.client.batch))
            return
        topics = self.topics
        match = _USUAL.fullmatch
        top = now + MAX_FUTURE
        keys: list[str] = []
        times: list[float] = []
        values: list[float] = []
        for topic, payload in pairs:
            key = topics.get(topic)
            if key is not None and len(payload) <= _USUAL_MAX:
                m = match(payload)
                if m is not None:
                    ts, value = float(m[1]), float(m[2])
                    if 0.0 <= ts <= top and -MAX_ABS <= value <= MAX_ABS:
                        keys.append(key)
                        times.append(ts)
                        values.append(value)
                        if len(keys) >= VALUES_BATCH:
                            self._put(("vals", now, keys, times, values))
                            keys, times, values = [], [], []
                        continue
            items: list[tuple] = []  # the full parse: a value, a bad payload, or both
            _message_items(items, topic.decode("utf-8", errors="replace"), key, payload, now)
            if keys:
                self._put(("vals", now, keys, times, values))
                keys, times, values = [], [], []
            self._put(("many", items))
        if keys:
            self._put(("vals", now, keys, times, values))
        if self.ack_later:
            self._put(("ack", self.client.batch))

    def release(self, batch: int) -> None:
        """The values of batches up to ``batch`` are stored: acknowledge them."""
        self.client.release(batch)

    def stop(self) -> None:
        self.client.stop()


class PahoMqttSource:
    """QoS 1 subscription in a persistent session with paho-mqtt 2.x (MQTT 5): ``[live]
    mqtt_client = "paho"``, the default.

    The client id is fixed (``[live] client_id``) and connects with ``clean_start = False`` and
    a session that never expires, so the broker keeps the subscription and queues QoS 1
    messages while the monitor or the broker is away; the subscription is (re)made in
    ``on_connect`` anyway, since a broker without persistence forgets sessions.  paho
    reconnects by itself with a backoff of ``reconnect`` .. 10 seconds.
    """

    def __init__(
        self, url: str, topics: dict[str, str], *, client_id: str, qos: int, reconnect: float,
        template: str, ack: str = "commit",
    ):  # fmt: skip
        import paho.mqtt.client as mqtt

        self.host, self.port, user, password = _broker(url)
        self.topics = topics
        self.filter = subscription_filter(template)
        self.qos = qos
        self._mqtt = mqtt
        self.ack_later = ack == "commit" and qos == 1
        self.client = mqtt.Client(
            callback_api_version=mqtt.CallbackAPIVersion.VERSION2,
            client_id=client_id,
            protocol=mqtt.MQTTv5,
            manual_ack=self.ack_later,  # client.ack() once the value is stored
        )
        self._seq = 0  # messages numbered as they arrive (the ("ack", n) items)
        self._owed: list[tuple[int, int]] = []  # (number, mid) not acknowledged yet
        self._lock = threading.Lock()
        if user:
            self.client.username_pw_set(user, password)
        self.client.reconnect_delay_set(min_delay=max(1, int(reconnect)), max_delay=10)
        self.client.max_queued_messages_set(0)
        self.connected = threading.Event()
        self.subscribed = threading.Event()  # the broker granted the subscription
        self._down_since: float | None = None
        self._put: Put | None = None

    def start(self, put: Put) -> None:
        from paho.mqtt.packettypes import PacketTypes
        from paho.mqtt.properties import Properties

        self._put = put
        c = self.client
        c.on_connect = self._on_connect
        c.on_disconnect = self._on_disconnect
        c.on_message = self._on_message
        c.on_subscribe = self._on_subscribe
        props = Properties(PacketTypes.CONNECT)
        props.SessionExpiryInterval = 0xFFFFFFFF  # never expires
        # said explicitly (absent, Mosquitto applies its max_inflight_messages, default 20,
        # which stalls acknowledgements after the commit): arxfdi.live.mqtt.connect_packet
        props.ReceiveMaximum = 65535
        c.connect_async(self.host, self.port, keepalive=10, clean_start=False, properties=props)
        c.loop_start()

    def _on_connect(self, client, userdata, flags, reason_code, properties) -> None:
        if reason_code.is_failure:
            log.warning("mqtt: connection refused by %s:%s: %s", self.host, self.port, reason_code)
            return
        client.subscribe(self.filter, qos=self.qos)
        log.info(
            "mqtt: connected to %s:%s (session present: %s), subscribed to %s",
            self.host, self.port, flags.session_present, self.filter,
        )  # fmt: skip
        if self._down_since is not None:
            self._put(("count", "reconnects", 1))
            self._down_since = None
        self.connected.set()

    def _on_subscribe(self, client, userdata, mid, reason_codes, properties) -> None:
        refused = [rc for rc in reason_codes if rc.is_failure]
        if refused:
            log.warning("mqtt: subscription to %s refused: %s", self.filter, refused[0])
            return
        self.subscribed.set()

    def _on_disconnect(self, client, userdata, flags, reason_code, properties) -> None:
        self.connected.clear()
        self.subscribed.clear()
        with self._lock:  # the broker delivers them again on the next connection
            self._owed = []
        if self._down_since is None:
            self._down_since = time.time()
        log.warning("mqtt: disconnected from %s:%s (%s)", self.host, self.port, reason_code)

    def _on_message(self, client, userdata, msg) -> None:
        items: list[tuple] = []
        _message_items(
            items, msg.topic, self.topics.get(msg.topic), msg.payload, time.time(), bool(msg.dup)
        )
        if items:
            self._put(("many", items))
        if self.ack_later and msg.qos == 1:
            sock = client.socket()
            if QUICKACK is not None and sock is not None:  # as arxfdi.live.mqtt does
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.IPPROTO_TCP, QUICKACK, 1)
            with self._lock:
                self._seq += 1
                self._owed.append((self._seq, msg.mid))
                n = self._seq
            self._put(("ack", n))

    def release(self, batch: int) -> None:
        """The values of messages up to number ``batch`` are stored: acknowledge them
        (``Client.ack``; those owed on a lost connection the broker delivers again)."""
        with self._lock:
            done = [mid for n, mid in self._owed if n <= batch]
            self._owed = [(n, mid) for n, mid in self._owed if n > batch]
        for mid in done:
            self.client.ack(mid, 1)

    def stop(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


# ---------------------------------------------------------------------- OPC UA
class OpcUaSource:
    """Data-change subscriptions with source timestamps on an OPC UA server (asyncua).

    The notification of a value carries its DataValue: the *source* timestamp is the sample's
    time (the server timestamp when the source gave none, the arrival time when neither is set;
    both counted as ``no_source_ts``); a bad StatusCode is a missing value.  Monitored items use
    the trigger StatusValueTimestamp, so a sample that repeats the previous value still arrives.
    On any failure (server gone, keep-alive read failing) the client is dropped, a new one
    connects with a backoff of ``reconnect`` .. 2 seconds and subscribes again; the time
    without connection is put as a ``gap``.
    """

    def __init__(
        self, url: str, nodes: dict[str, str], *, period: float, reconnect: float,
    ):  # fmt: skip
        if not url.startswith("opc.tcp://"):
            raise ConfigError(f"[live] url {url!r}: expected opc.tcp://HOST:PORT")
        self.url = url
        self.nodes = dict(nodes)
        self.period = period
        self.reconnect = reconnect
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.connected = threading.Event()
        self.connects = 0
        # asyncua logs every failed publish with a traceback; the monitor logs its own line
        logging.getLogger("asyncua").setLevel(logging.CRITICAL)

    def start(self, put: Put) -> None:
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main(put)), daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)

    async def _main(self, put: Put) -> None:
        delay = self.reconnect
        while not self._stop.is_set():
            try:
                await self._session(put)
            except Exception as exc:  # any failure: drop the client, make a new one
                log.warning("opcua: %s: %s", self.url, str(exc) or type(exc).__name__)
            if self.connects and self._down_since is None:
                self._down_since = time.time()
            if self._stop.is_set():
                break
            if self.connected_once_now:
                delay = self.reconnect
                self.connected_once_now = False
            await asyncio.sleep(delay)
            delay = min(2 * delay, MAX_RECONNECT_DELAY)

    _down_since: float | None = None
    connected_once_now = False

    async def _session(self, put: Put) -> None:
        from asyncua import Client, ua

        client = Client(self.url, timeout=4)
        handler = _Handler(self, put)
        try:
            await client.connect()
            sub = await client.create_subscription(max(10.0, self.period * 1000 / 4), handler)
            keys = list(self.nodes)
            requests = []
            for i, key in enumerate(keys):
                node = client.get_node(self.nodes[key])
                rv = ua.ReadValueId()
                rv.NodeId = node.nodeid
                rv.AttributeId = ua.AttributeIds.Value
                mp = ua.MonitoringParameters()
                mp.ClientHandle = 1000 + i
                mp.SamplingInterval = 0.0
                mp.QueueSize = 100
                mp.DiscardOldest = True
                flt = ua.DataChangeFilter()
                flt.Trigger = ua.DataChangeTrigger.StatusValueTimestamp
                mp.Filter = flt
                mir = ua.MonitoredItemCreateRequest()
                mir.ItemToMonitor = rv
                mir.MonitoringMode = ua.MonitoringMode.Reporting
                mir.RequestedParameters = mp
                requests.append(mir)
                handler.keys[str(node.nodeid)] = key
            results = await sub.create_monitored_items(requests)
            for key, res in zip(keys, results, strict=True):
                if isinstance(res, ua.StatusCode):
                    put(
                        (
                            "bad",
                            f"opcua:{self.nodes[key]}",
                            f"cannot subscribe: {res}",
                            "",
                            time.time(),
                        )
                    )
            self.connects += 1
            self.connected_once_now = True
            self.connected.set()
            if self._down_since is not None:
                put(("count", "reconnects", 1))
                put(("gap", self._down_since, time.time(), f"opcua: no connection to {self.url}"))
                self._down_since = None
            log.info("opcua: connected to %s, %d node(s) subscribed", self.url, len(keys))
            while not self._stop.is_set():
                await asyncio.sleep(0.25)
                if handler.failed:
                    raise ConnectionError("subscription failed")
                await asyncio.wait_for(client.check_connection(), timeout=2.0)
        finally:
            self.connected.clear()
            try:
                await asyncio.wait_for(client.disconnect(), timeout=2.0)
            except Exception:  # the server may be gone: the socket is dropped with the client
                pass


class _Handler:
    def __init__(self, src: OpcUaSource, put: Put):
        self.src = src
        self.put = put
        self.keys: dict[str, str] = {}
        self.failed = False
        self.seen: set[str] = set()  # nodes whose first notification (the current value) came

    def datachange_notification(self, node, val, data) -> None:
        now = time.time()
        key = self.keys.get(str(node.nodeid))
        if key is None:
            return
        dv = data.monitored_item.Value
        ts = dv.SourceTimestamp or dv.ServerTimestamp
        if ts is None:
            self.put(("count", "no_source_ts", 1))
            t = now
        else:
            if dv.SourceTimestamp is None:
                self.put(("count", "no_source_ts", 1))
            t = ts.timestamp() if ts.tzinfo is not None else _utc_seconds(ts)
        status = dv.StatusCode
        good = status is None or status.is_good()
        value = math.nan
        if good:
            try:
                value = float(val)
            except (TypeError, ValueError, OverflowError):
                self.put(("bad", f"opcua:{self.src.nodes[key]}", f"value {val!r} is not a number",
                          "", now))  # fmt: skip
                value = math.nan
            if not math.isfinite(value) or abs(value) > MAX_ABS:
                value = math.nan
        if key not in self.seen:  # the value the server had when the item was created
            self.seen.add(key)
            self.put(("vi", key, t, value, now))
        else:
            self.put(("v", key, t, value, now))

    def status_change_notification(self, status) -> None:
        self.failed = True


def _utc_seconds(dt) -> float:
    import datetime as _dt

    return dt.replace(tzinfo=_dt.UTC).timestamp()
