"""The run table: one row per run, in Parquet (pyarrow) and CSV, plus a journal.

While a sweep runs, each finished row is appended to ``runs.jsonl`` (one JSON object per
line, flushed and synced), so that a sweep stopped at any point - Ctrl-C, a killed
process, a lost cluster - keeps every finished run.  ``table.parquet`` and ``table.csv``
are rewritten atomically from all rows at the end (and every few seconds).  Rerunning
with the same output directory reads both and skips every run whose key is present.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from encircle._io import atomic_output_path, atomic_write_text

TABLE = "table.parquet"
CSV = "table.csv"
JOURNAL = "runs.jsonl"


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "item"):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _encode_row(row: Mapping[str, Any]) -> str:
    clean = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}
    # inf is kept (JSON "Infinity"): e.g. a formation error that never became finite
    return json.dumps(clean, default=_json_default, allow_nan=True, sort_keys=True)


class Journal:
    """Append-only JSON-lines file of finished rows (fsynced per line)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()

    def append(self, row: Mapping[str, Any]) -> None:
        self._fh.write(_encode_row(row) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


def read_journal(path: Path) -> list[dict[str, Any]]:
    """Rows of a journal; a torn last line (a killed process) is ignored."""
    rows: list[dict[str, Any]] = []
    if not path.exists():
        return rows
    for line in path.read_text(encoding="utf-8").splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            obj = json.loads(line)
            if isinstance(obj, dict) and "key" in obj:
                rows.append(obj)
    return rows


def read_table(path: Path) -> list[dict[str, Any]]:
    """Rows of a Parquet table written by :func:`write_tables` (empty if absent)."""
    if not path.exists():
        return []
    import pyarrow.parquet as pq

    rows: list[dict[str, Any]] = pq.read_table(path).to_pylist()
    return rows


def existing_rows(out: Path) -> dict[str, dict[str, Any]]:
    """Every finished row found in ``out`` (table, then journal), by run key."""
    found: dict[str, dict[str, Any]] = {}
    for row in [*read_table(out / TABLE), *read_journal(out / JOURNAL)]:
        found[str(row["key"])] = row
    return found


def _column_type(values: Sequence[Any]) -> str:
    present = [v for v in values if v is not None]
    if not present:
        return "null"
    if all(isinstance(v, bool) for v in present):
        return "bool"
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return "int"
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return "float"
    if all(isinstance(v, str) for v in present):
        return "str"
    return "json"


def columns_of(rows: Iterable[Mapping[str, Any]], first: Sequence[str] = ()) -> list[str]:
    """Column names: ``first`` then every other key in order of appearance."""
    cols = list(first)
    seen = set(cols)
    for row in rows:
        for k in row:
            if k not in seen:
                seen.add(k)
                cols.append(k)
    return cols


def to_arrow(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> Any:
    """A ``pyarrow.Table`` of ``rows``; mixed int/float columns become float, anything
    else that is not one scalar type (lists, mixed types) becomes JSON text."""
    import pyarrow as pa

    arrays = {}
    for col in columns:
        values = [row.get(col) for row in rows]
        kind = _column_type(values)
        if kind == "float":
            values = [None if v is None else float(v) for v in values]
            arrays[col] = pa.array(values, type=pa.float64())
        elif kind == "int":
            arrays[col] = pa.array(values, type=pa.int64())
        elif kind == "bool":
            arrays[col] = pa.array(values, type=pa.bool_())
        elif kind == "str":
            arrays[col] = pa.array(values, type=pa.string())
        elif kind == "null":
            arrays[col] = pa.array(values, type=pa.float64())
        else:
            arrays[col] = pa.array(
                [None if v is None else json.dumps(v, default=_json_default) for v in values],
                type=pa.string(),
            )
    return pa.table(arrays)


def _csv_cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (list, dict)):
        return json.dumps(v, default=_json_default)
    return str(v)


def csv_text(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> str:
    """CSV text of ``rows`` (floats with full precision, empty cell for None)."""
    import csv

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow([_csv_cell(row.get(c)) for c in columns])
    return buf.getvalue()


def write_tables(
    out: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str]
) -> tuple[Path, Path]:
    """Write ``table.parquet`` and ``table.csv`` atomically; returns both paths."""
    import pyarrow.parquet as pq

    out.mkdir(parents=True, exist_ok=True)
    table = to_arrow(rows, columns)
    with atomic_output_path(out / TABLE) as tmp:
        pq.write_table(table, tmp)
    atomic_write_text(out / CSV, csv_text(rows, columns))
    return out / TABLE, out / CSV
