#!/usr/bin/env python3
"""Opens the tables of a results folder (what `outputs:` of a pipeline wrote) with pyarrow and
DuckDB, prints them, and asserts the documented columns and types.

    python3 tools/check_results.py results/quick

Every `*.parquet` file in the folder (not recursive) is recognized by its columns: a `summary`
table (series, n, mean, std, median, mode, min, max, shift_std, nan_count), a `bins` table
(series, bin_lo, bin_hi, count, density) or a `scores` table (id, score, detail columns). The
folder must hold at least one summary table; every PNG in it must be a PNG. Exits non-zero with
a message on the first failed check.

Needs pyarrow and duckdb (`pip install pyarrow duckdb`).
"""

import math
import pathlib
import sys

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

# Column name -> (pyarrow type, DuckDB type), in the documented order.
SUMMARY = {
    "series": (pa.string(), "VARCHAR"),
    "n": (pa.int64(), "BIGINT"),
    "mean": (pa.float64(), "DOUBLE"),
    "std": (pa.float64(), "DOUBLE"),
    "median": (pa.float64(), "DOUBLE"),
    "mode": (pa.float64(), "DOUBLE"),
    "min": (pa.float64(), "DOUBLE"),
    "max": (pa.float64(), "DOUBLE"),
    "shift_std": (pa.float64(), "DOUBLE"),
    "nan_count": (pa.int64(), "BIGINT"),
}
BINS = {
    "series": (pa.string(), "VARCHAR"),
    "bin_lo": (pa.float64(), "DOUBLE"),
    "bin_hi": (pa.float64(), "DOUBLE"),
    "count": (pa.int64(), "BIGINT"),
    "density": (pa.float64(), "DOUBLE"),
}
# Scores tables have detail columns after these two.
SCORES = {
    "id": (pa.uint32(), "UINTEGER"),
    "score": (pa.float64(), "DOUBLE"),
}


class CheckFailed(Exception):
    pass


def check(condition, message):
    if not condition:
        raise CheckFailed(message)


def kind_of(schema):
    names = schema.names
    if names[: len(SUMMARY)] == list(SUMMARY):
        return "summary", SUMMARY
    if names == list(BINS):
        return "bins", BINS
    if names[:2] == list(SCORES):
        return "scores", SCORES
    return None, None


def check_types(path, table, columns, kind):
    for name, (arrow_type, _) in columns.items():
        got = table.schema.field(name).type
        check(got == arrow_type, f"{path}: {kind} column `{name}` is {got}, expected {arrow_type}")
    if kind == "summary":
        check(len(table.schema.names) == len(SUMMARY),
              f"{path}: summary has extra columns {table.schema.names[len(SUMMARY):]}")


def check_duckdb(path, columns, kind):
    con = duckdb.connect()
    described = con.execute("DESCRIBE SELECT * FROM read_parquet(?)", [str(path)]).fetchall()
    types = {row[0]: row[1] for row in described}
    for name, (_, duck_type) in columns.items():
        check(types.get(name) == duck_type,
              f"{path}: DuckDB reads {kind} column `{name}` as {types.get(name)}, expected {duck_type}")
    print(f"-- DuckDB: {path.name}")
    con.sql(f"SELECT * FROM read_parquet('{path}')").show(max_rows=12)
    return con


def check_summary(path, table, con):
    rows = table.to_pylist()
    check(len(rows) >= 1, f"{path}: summary has no rows")
    names = [r["series"] for r in rows]
    check(len(set(names)) == len(names), f"{path}: a series appears twice: {names}")
    for r in rows:
        where = f"{path}: series `{r['series']}`"
        check(r["n"] >= 1, f"{where}: n = {r['n']}")
        check(r["nan_count"] >= 0, f"{where}: nan_count = {r['nan_count']}")
        check(r["min"] <= r["median"] <= r["max"], f"{where}: median outside [min, max]")
        check(r["min"] <= r["mean"] <= r["max"], f"{where}: mean outside [min, max]")
        check(r["min"] <= r["mode"] <= r["max"], f"{where}: mode outside [min, max]")
        check((r["std"] is None) == (r["n"] == 1), f"{where}: std must be null exactly when n = 1")
        if r["std"] is not None:
            check(r["std"] >= 0 and math.isfinite(r["std"]), f"{where}: std = {r['std']}")
    # The same numbers through SQL.
    total = con.execute(f"SELECT sum(n) FROM read_parquet('{path}')").fetchone()[0]
    check(total == sum(r["n"] for r in rows), f"{path}: DuckDB sum(n) = {total}")


def check_bins(path, table):
    rows = table.to_pylist()
    for r in rows:
        check(r["bin_lo"] < r["bin_hi"], f"{path}: bin [{r['bin_lo']}, {r['bin_hi']}]")
        check(r["count"] >= 0 and r["density"] >= 0, f"{path}: negative count or density")


def main(argv):
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[0], file=sys.stderr)
        print("usage: check_results.py RESULTS_DIR", file=sys.stderr)
        return 2
    folder = pathlib.Path(argv[1])
    if not folder.is_dir():
        print(f"error: {folder}: not a folder", file=sys.stderr)
        return 1
    found = {"summary": 0, "bins": 0, "scores": 0}
    try:
        for path in sorted(folder.glob("*.parquet")):
            table = pq.read_table(path)
            kind, columns = kind_of(table.schema)
            if kind is None:
                print(f"-- {path.name}: not a summary, bins or scores table; columns "
                      f"{table.schema.names}")
                continue
            found[kind] += 1
            check_types(path, table, columns, kind)
            print(f"-- pyarrow: {path.name} ({kind}, {table.num_rows} rows)")
            print(table.slice(0, 12).to_pandas().to_string() if _has_pandas() else table.slice(0, 12))
            con = check_duckdb(path, columns, kind)
            if kind == "summary":
                check_summary(path, table, con)
            elif kind == "bins":
                check_bins(path, table)
        for path in sorted(folder.glob("*.png")):
            check(path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{path}: not a PNG")
            print(f"-- {path.name}: PNG, {path.stat().st_size} bytes")
        check(found["summary"] >= 1, f"{folder}: no summary table (*.parquet)")
    except CheckFailed as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"ok: {found['summary']} summary, {found['bins']} bins, {found['scores']} scores tables")
    return 0


def _has_pandas():
    try:
        import pandas  # noqa: F401
    except ImportError:
        return False
    return True


if __name__ == "__main__":
    sys.exit(main(sys.argv))
