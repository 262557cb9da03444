"""A fleet dataset from a folder of tables, one loop per file (``arxfdi fleet convert``).

Historian exports often come as one CSV per loop, while a fleet dataset is Parquet
(docs/fleet.md, *Dataset*).  :func:`tables_to_dataset` reads every table of a folder with
:func:`arxfdi.io.data.read_table`, the reading of ``arxfdi diagnose`` (docs/data.md: the
separator sniffed, decimal commas of ``;``/tab files, units rows and repeated headers skipped,
files without a header row), and writes it as the partition ``loop=NAME/part-0.parquet``, NAME
the file name without its suffix (percent-encoded in the folder name, as the dataset reader
decodes it).  A column every filled cell of which reads as a number, as ``diagnose`` reads it,
is written as float64 (missing cells NaN); any other column (time stamps, text) is written as
its text, which the fleet reads the way ``diagnose`` reads text cells.  So the fleet's events
of a loop are those ``arxfdi diagnose`` gives for its file (tests/test_fleet_convert.py).

Nothing is overwritten: DEST must be absent or an empty folder.  Each file is written to a
temporary name and renamed, so an interrupted conversion leaves no half-written partition.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import pandas as pd

from arxfdi.errors import DataError
from arxfdi.io.data import TEXT_SUFFIXES, _numeric_column, read_table

__all__ = ["ConvertResult", "table_files", "tables_to_dataset"]


@dataclass
class ConvertResult:
    """What :func:`tables_to_dataset` wrote: ``loops`` ``{loop: (file, rows)}`` in name order,
    ``messages`` what reading said (units rows skipped, no header row, ...)."""

    dest: Path
    loops: dict[str, tuple[Path, int]] = field(default_factory=dict)
    messages: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """One line: how many loops and rows were written, and the command that runs them."""
        rows = sum(r for _, r in self.loops.values())
        return (
            f"{len(self.loops)} loop(s) written to {self.dest} "
            f"({rows} rows; arxfdi fleet diagnose {self.dest} --config ...)"
        )


def _loop_name(path: Path) -> str:
    name = path.name
    for suffix in sorted(TEXT_SUFFIXES, key=len, reverse=True):
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def table_files(src: Path) -> list[Path]:
    """The text tables directly in folder ``src`` (the suffixes :func:`read_table` reads as
    text), sorted by name; hidden files are skipped."""
    return sorted(
        p
        for p in src.iterdir()
        if p.is_file() and not p.name.startswith(".") and p.name.lower().endswith(TEXT_SUFFIXES)
    )


def _as_columns(frame: pd.DataFrame, source: str) -> pd.DataFrame:
    """Numbers where every cell reads as one (module docstring), the text elsewhere."""
    out = {}
    for col in frame.columns:
        try:
            out[str(col)] = _numeric_column(frame, col, source)
        except DataError:
            out[str(col)] = frame[col].astype("string").to_numpy(dtype=object)
    return pd.DataFrame(out)


def tables_to_dataset(src: str | Path, dest: str | Path) -> ConvertResult:
    """Write the tables of folder ``src`` as the fleet dataset ``dest`` (module docstring)."""
    src, dest = Path(src), Path(dest)
    if not src.is_dir():
        raise DataError(f"{src}: folder not found")
    if dest.exists() and (not dest.is_dir() or any(dest.iterdir())):
        raise DataError(f"{dest}: exists and is not an empty folder; give a new folder")
    files = table_files(src)
    if not files:
        raise DataError(
            f"{src}: no tables to convert ({', '.join(sorted(set(TEXT_SUFFIXES)))} files)"
        )
    names: dict[str, Path] = {}
    for f in files:
        n = _loop_name(f)
        if n in names:
            raise DataError(f"{f}: loop {n!r} also comes from {names[n].name}; rename one")
        names[n] = f
    result = ConvertResult(dest)
    for n, f in sorted(names.items()):
        frame = read_table(f)
        result.messages += list(frame.attrs.get("messages", []))
        table = _as_columns(frame, str(f))
        part = dest / f"loop={quote(n, safe='')}"
        part.mkdir(parents=True, exist_ok=True)
        tmp = part / ".part-0.parquet.tmp"
        table.to_parquet(tmp, index=False)
        os.replace(tmp, part / "part-0.parquet")
        result.loops[n] = (f, len(table))
    return result
