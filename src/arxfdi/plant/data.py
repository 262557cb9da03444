"""A plant's data file on the sample grid (the time policy of docs/data.md)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from arxfdi.io.data import read_table, signals_from_frame
from arxfdi.io.timebase import RunData, _to_grid, frame_timebase, testable_message
from arxfdi.model.structure import ARXStructure

__all__ = ["load_plant_data"]

if TYPE_CHECKING:
    from arxfdi.plant.diagnoser import PlantDiagnoser

CHECKPOINT_FORMAT = 2


def load_plant_data(path: str | Path, diag: PlantDiagnoser) -> RunData:
    """Read ``path`` (CSV or Parquet with the plant's signal columns) onto the sample grid.

    The time policy is that of single-subsystem configs (docs/data.md, ``[data]`` of the
    plant config); ``RunData.y`` holds the signals in :attr:`PlantDiagnoser.signals` order
    (``u`` is empty).  As for one subsystem (:func:`arxfdi.io.timebase.load_run_data`), a
    subsystem where fewer than half of the samples can carry a window is named in
    ``RunData.messages`` (:func:`~arxfdi.io.timebase.testable_message`): its structure from
    ``diag.subsystems`` or, for a start config, the starting orders of ``[[subsystems]]``.
    """
    frame = read_table(path)
    source = str(path)
    names = list(diag.signals)
    y, u = signals_from_frame(frame, names[0], names[1:], source=source)
    X = np.column_stack((y, u))
    dc = diag.config.data
    tb = frame_timebase(frame, dc, source)
    Xg = _to_grid(X, tb, dc.interpolate)
    pos = {name: i for i, name in enumerate(names)}
    m = diag.config.detection.half_window
    for s in _structures(diag):
        cols = [pos[n] for n in s.input_names]
        complete = s.complete(Xg[:, pos[s.output]], Xg[:, cols])
        blind = testable_message(complete, m, f"{source} (subsystem {s.output!r})")
        if blind:
            tb.messages.append(blind)
    return RunData(frame, Xg, np.empty((tb.n_grid, 0)), tb)


def _structures(diag) -> list[ARXStructure]:
    subs = getattr(diag, "subsystems", None)
    if subs:
        return [d.structure for d in subs]
    return [
        ARXStructure(sub.output, sub.na, [i.model_dump() for i in sub.inputs])
        for sub in diag.config.subsystems
    ]
