"""Reading measured data: CSV or Parquet tables with named columns, validated cell by cell.

Row numbers in messages are 0-based data rows (the sample index), as everywhere in arxfdi;
CSV messages also give the line number in the file (header = line 1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from arxfdi.errors import DataError

__all__ = ["read_table", "signals_from_frame"]


def _sniff_separator(path: Path, name: str) -> str:
    """The field separator of a text table: tab for ``.tsv``; otherwise, of ``;``, tab and
    ``,`` (in that order of preference), one that splits the first lines into the same number
    (> 1) of fields; failing that, the one that splits the header line into the most fields
    (``,`` on a tie).  A ``;`` that splits every line alike is the separator even where the
    names hold commas (``Flow, l/min;T, degC`` with decimal commas in the rows, where ``,``
    would split every line alike too)."""
    if name.endswith(".tsv"):
        return "\t"
    import gzip

    opener = gzip.open if name.endswith(".gz") else open
    lines: list[str] = []
    with opener(path, "rt", encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.strip():
                lines.append(line.rstrip("\r\n"))
            if len(lines) >= 20:
                break
    if not lines:
        return ","
    for sep in (";", "\t", ","):
        counts = {line.count(sep) for line in lines}
        if len(counts) == 1 and counts.pop() > 0:
            return sep
    counts = {sep: lines[0].count(sep) for sep in (",", ";", "\t")}
    best = max(counts, key=lambda k: (counts[k], k == ","))
    if counts[best] > 0:
        return best
    # none of them: runs of blanks, as in the whitespace-aligned numbers of ``.dat`` files
    # (the Braatz Tennessee Eastman sets, DaISy), when they split every line alike
    fields = {len(line.split()) for line in lines}
    if len(fields) == 1 and fields.pop() > 1:
        return WHITESPACE
    return ","


#: The separator "runs of blanks" (:func:`_sniff_separator`).
WHITESPACE = r"\s+"


def _headerless(path: Path, name: str, sep: str) -> bool:
    """True when the first non-blank line of a text table holds only numbers: a file of
    numbers without a header row (its columns are then named by position)."""
    import gzip

    opener = gzip.open if name.endswith(".gz") else open
    with opener(path, "rt", encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.strip():
                cells = line.split() if sep == WHITESPACE else line.rstrip("\r\n").split(sep)
                cells = [c.strip() for c in cells]
                if sep != ",":
                    cells = [c.replace(",", ".") for c in cells]
                return all(_is_number(c) for c in cells) and len(cells) > 0
    return False


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return text.lower() not in {"nan", "inf", "+inf", "-inf", "infinity"}


def _drop_non_data_rows(df: pd.DataFrame, source: str, decimal_comma: bool = False) -> pd.DataFrame:
    """Rows of a CSV that are not data, dropped and said: a repeated header (every cell its
    column's name: exports appended to each other) and a units row right below the header
    (every filled cell text that is not a number, at least half of them filled, the next
    rows numbers; with ``decimal_comma``, as in ``;``/tab files, "12,5" is a number).  The
    file line of each remaining row is kept for messages (``attrs["file_lines"]``)."""

    def numbers(cells: pd.Series) -> pd.Series:
        if decimal_comma:
            cells = cells.str.replace(",", ".", regex=False)
        return pd.to_numeric(cells, errors="coerce")

    if df.empty:
        return df
    cols = [str(c) for c in df.columns]

    def stripped(rows: pd.DataFrame) -> pd.DataFrame:
        return rows.astype("string").apply(lambda c: c.str.strip())

    # a repeated header: only rows whose first cell is the first name need the full check
    # (stripping every cell of a large file cost half of reading it)
    lead = df.iloc[:, 0].astype("string").str.strip() == cols[0]
    cand = np.flatnonzero(lead.to_numpy(dtype=bool, na_value=False))
    drop = np.zeros(len(df), dtype=bool)
    if cand.size:
        same = stripped(df.iloc[cand]).to_numpy() == np.asarray(cols, dtype=object)
        drop[cand] = np.all(same, axis=1)
    msgs = []
    if drop.any():
        lines = ", ".join(str(int(i) + 2) for i in np.flatnonzero(drop)[:5])
        more = " ..." if drop.sum() > 5 else ""
        msgs.append(f"{source}: {int(drop.sum())} repeated header row(s) skipped (file line(s) "
                    f"{lines}{more})")  # fmt: skip
    head = stripped(df.iloc[:21])
    first = head.iloc[0]
    filled = first.notna() & (first != "")
    # "NaN", "null", ... are missing values of a data row, not units
    textual = filled & numbers(first).isna() & ~first.isin(_NA_TEXT)
    units_like = bool((textual == filled).all()) and 2 * int(filled.sum()) >= len(cols)
    if not drop[0] and len(df) > 1 and units_like:
        nxt = head.iloc[1:]
        numeric_below = [
            numbers(nxt[c].replace("", np.nan).dropna()).notna().all() for c in nxt.columns
        ]
        if sum(numeric_below) >= max(1, len(cols) - 1):  # a time column may be text
            drop[0] = True
            units = ", ".join(
                f"{c} [{u}]" for c, u in zip(cols[:4], first.tolist()[:4], strict=False)
            )
            msgs.append(f"{source}: file line 2 read as units, not data ({units}"
                        f"{' ...' if len(cols) > 4 else ''})")  # fmt: skip
    if not drop.any():
        return df
    lines = np.flatnonzero(~drop) + 2
    out = df.loc[~drop].reset_index(drop=True)
    out.attrs["file_lines"] = lines
    out.attrs["messages"] = msgs
    return out


#: File names read as delimited text.
TEXT_SUFFIXES = (".csv", ".txt", ".csv.gz", ".tsv", ".dat", ".dat.gz", ".txt.gz")


def read_table(path: str | Path) -> pd.DataFrame:
    """Read a CSV (``.csv``, ``.txt``, ``.tsv``, ``.dat``, also gzipped) or Parquet
    (``.parquet``, ``.pq``) table.

    Text: the separator is sniffed from the first lines (``;``, tab, ``,`` or runs of blanks,
    :func:`_sniff_separator`); with ``;`` or tab a decimal comma is read as a decimal point
    (:func:`_numeric_column`); repeated header rows and a units row below the header are
    skipped and said (``attrs["messages"]``, which the commands print).  A file whose first
    line holds only numbers has no header row: its columns are named by their 1-based
    position (``"1"``, ``"2"``, ...), and that is said.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: data file not found")
    name = path.name.lower()
    sep = ","
    headerless = False
    try:
        if name.endswith((".parquet", ".pq")):
            df = pd.read_parquet(path)
        elif name.endswith(TEXT_SUFFIXES):
            sep = _sniff_separator(path, name)
            headerless = _headerless(path, name, sep)
            df = pd.read_csv(path, sep=sep, dtype=str, keep_default_na=False,
                             header=None if headerless else "infer")  # fmt: skip
        else:
            raise DataError(f"{path}: unknown data format; use .csv, .tsv, .txt, .dat or .parquet")
    except DataError:
        raise
    except Exception as exc:  # pandas/pyarrow raise many types for unreadable files
        raise DataError(f"{path}: cannot read the table: {str(exc).splitlines()[0]}") from None
    csv = not name.endswith((".parquet", ".pq"))
    if csv and headerless:
        df.columns = [str(j + 1) for j in range(df.shape[1])]
        df.attrs["file_lines"] = np.arange(len(df)) + 1
        df.attrs["headerless"] = True
        msg = (f"{path}: no header row (line 1 holds numbers): its {df.shape[1]} columns are "
               f"named by their position, \"1\" .. \"{df.shape[1]}\" (e.g. output = \"1\" in "
               "the config), or give the file a header row naming them")  # fmt: skip
        if df.shape[1] > len(df):
            msg += (f"; it has more columns than rows ({df.shape[1]} x {len(df)}): if its "
                    "samples are columns (as in the Braatz d00.dat), transpose it")  # fmt: skip
        df.attrs["messages"] = [msg]
    elif csv:
        df = _drop_non_data_rows(df, str(path), decimal_comma=sep != ",")
    df.attrs["source"] = str(path)
    df.attrs["csv"] = csv
    df.attrs["decimal_comma"] = csv and sep != ","
    return df


_NA_TEXT = {
    "",
    "nan",
    "NaN",
    "NAN",
    "NA",
    "N/A",
    "null",
    "NULL",
    "None",
    "inf",
    "-inf",
    "+inf",
    "Inf",
    "-Inf",
}


def _numeric_column(df: pd.DataFrame, col: str, source: str) -> np.ndarray:
    s = df[col]
    if pd.api.types.is_numeric_dtype(s) and not pd.api.types.is_bool_dtype(s):
        return s.to_numpy(dtype=float, na_value=np.nan)
    text = s.astype("string").str.strip()
    if df.attrs.get("decimal_comma"):  # "12,5" and "1,2e-3" of a ;-separated export
        comma = text.str.fullmatch(r"[+-]?\d*,\d+(?:[eE][+-]?\d+)?").fillna(False)
        if comma.any():
            text = text.where(~comma, text.str.replace(",", ".", regex=False))
    values = pd.to_numeric(text, errors="coerce")
    bad = values.isna() & ~text.isna() & ~text.isin(_NA_TEXT)
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        lines = df.attrs.get("file_lines")
        file_line = int(lines[row]) if lines is not None else row + 2
        line = f" (file line {file_line})" if df.attrs.get("csv") else ""
        raise DataError(
            f"{source}: row {row}{line}, column {col!r}: {text.iloc[row]!r} is not a number"
        )
    out = values.to_numpy(dtype=float, na_value=np.nan)
    out[text.isin({"inf", "+inf", "Inf"}).to_numpy()] = np.inf
    out[text.isin({"-inf", "-Inf"}).to_numpy()] = -np.inf
    return out


def signals_from_frame(
    df: pd.DataFrame, output: str, inputs: tuple[str, ...], *, source: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Columns ``output`` and ``inputs`` as float arrays ``(y, u)`` (non-finite cells kept).

    Raises :class:`DataError` naming the source, row and column of a missing column or a cell
    that is not a number.
    """
    source = source or df.attrs.get("source", "data")
    missing = [c for c in (output, *inputs) if c not in df.columns]
    if missing:
        if df.attrs.get("headerless"):
            raise DataError(
                f"{source}: missing column(s) {missing}; the file has no header row (line 1 "
                f"holds numbers): its {df.shape[1]} columns are named by their position, "
                f'"1" .. "{df.shape[1]}"; name those in the config or give the file a '
                "header row"
            )
        raise DataError(
            f"{source}: missing column(s) {missing}; the table has {list(map(str, df.columns))}"
        )
    y = _numeric_column(df, output, source)
    u = (
        np.column_stack([_numeric_column(df, c, source) for c in inputs])
        if inputs
        else np.empty((len(df), 0))
    )
    return y, u


def first_nonfinite(df_values: np.ndarray, names: list[str]) -> tuple[int, str] | None:
    """``(row, column)`` of the first non-finite value, or ``None``."""
    bad = ~np.isfinite(df_values)
    if not bad.any():
        return None
    row, col = np.argwhere(bad)[0]
    return int(row), names[int(col)]
