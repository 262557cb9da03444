"""Values an MQTT broker delivers again (DUP flag) are counted ``redelivered``, not ``late``.

With acknowledgements after the commit (``[live] ack = "commit"``) a restarted monitor gets
again every message it had not acknowledged; those of slots already stored are dropped and
counted apart from values that really came late (docs/live.md, *From messages to samples*).
"""

from __future__ import annotations

import json

import numpy as np
import tomli_w

from arxfdi.live.config import load_monitor_config
from arxfdi.live.monitor import Monitor
from arxfdi.live.sources import MqttSource, topic_map
from arxfdi.live.store import Store
from arxfdi.model.annealing import ANNEALING_STRUCTURE as S
from arxfdi.model.annealing import annealing_config, simulate_annealing

SIGNALS = (S.output, *S.input_names)
T0 = 1.75e9


def _setup(tmp_path):
    sub = annealing_config(sigma1=0.2)
    sub["detection"] = {"mode": "default", "half_window": 10, "warmup": 30}
    (tmp_path / "t2.toml").write_text(tomli_w.dumps(sub))
    cfg = {
        "live": {
            "source": "mqtt",
            "url": "mqtt://127.0.0.1:1",
            "topic": "p/{signal}",
            "period": 1.0,
            "units": [{"name": "u0", "config": "t2.toml"}],
        }
    }
    (tmp_path / "m.toml").write_text(tomli_w.dumps(cfg))
    mcfg = load_monitor_config(tmp_path / "m.toml")
    src = MqttSource(
        "mqtt://127.0.0.1:1", topic_map(mcfg.live.topic, mcfg.units), client_id="t", qos=1,
        reconnect=1.0, template="p/{signal}",
    )  # fmt: skip
    return mcfg, src


def test_redelivered_values_of_stored_slots_are_counted_apart_from_late_ones(tmp_path):
    cfg, src = _setup(tmp_path)
    y, u = simulate_annealing(20, sigma_e=0.2, rng=4)
    data = np.column_stack([y, u])

    def pairs(k, signals=range(len(SIGNALS))):
        return [
            (f"p/u0/{SIGNALS[j]}".encode(), json.dumps({"ts": T0 + k, "value": v}).encode())
            for j, v in ((j, data[k, j]) for j in signals)
        ]

    store = Store.open(str(tmp_path / "s.db"))
    mon = Monitor(cfg, store, writer=False)
    mon.resume()
    items: list[tuple] = []
    src._put = items.append

    def deliver(batch, dups=()):
        src._on_messages(batch, T0 + 30, dups)
        while items:
            mon.handle(items.pop(0))
        mon.process()

    for k in range(10):
        deliver(pairs(k))
    deliver(pairs(11, [0, 1, 2]))  # slot 11 open, three of five signals
    mon.commit()
    # the broker sends again what was not acknowledged (DUP): samples 6..9, slot 11's three
    # values and sample 10, never received; one value of sample 3 comes late without DUP
    again = [p for k in range(6, 10) for p in pairs(k)] + pairs(11, [0, 1, 2]) + pairs(10)
    deliver(again + pairs(3, [4]), list(range(len(again))))
    deliver(pairs(11, [3, 4]))
    mon.commit(final=True)
    m = store.metrics()
    store.close()
    assert m["redelivered"] == 4 * 5 + 3  # stored slots and values an open slot held
    assert m["late"] == 1 and m["duplicates"] == 0
    assert m["samples"] == 12  # sample 10 redelivered but new here: used, then slot 11
