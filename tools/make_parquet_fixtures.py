#!/usr/bin/env python3
"""Writes tests/fixtures/parquet/: small voxels, meshes and scores tables as analysis tools write
them (pyarrow, polars, DuckDB, fastparquet), one file per codec and layout, and
tests/fixtures/parquet/expected.json with what every file holds (the test oracle) and which
files must be refused, with the column and row the error must name.

Every codec: snappy, gzip, lz4 (LZ4_RAW as pyarrow, polars and DuckDB write it; the deprecated
LZ4 codec id with Hadoop framing, as parquet-mr/Spark write it, and with a bare LZ4 block, as
fastparquet writes it), brotli, zstd, uncompressed. Layouts: dictionary-encoded and plain pages,
several row groups, data page v2, BYTE_STREAM_SPLIT floats, `large_list`/`large_utf8`/
`large_binary`, views (polars), plain lists where our schema has fixed-size lists (DuckDB has
none in Parquet), binary where our schema has fixed-size binary, and nullable columns (every
pyarrow file: fields are nullable by default) with and without nulls.

Run from the repository root with pyarrow, polars, duckdb and fastparquet installed:

    python3 tools/make_parquet_fixtures.py
"""

import json
import pathlib
import struct

import cramjam
import duckdb
import fastparquet
import fastparquet.compression
import pandas as pd
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

OUT = pathlib.Path("tests/fixtures/parquet")
CODECS = ["snappy", "gzip", "lz4", "brotli", "zstd", "none"]

# --- the contents --------------------------------------------------------------------------

SCORES = {
    "id": [3, 5, 8, 13, 21],
    "score": [0.5, 1.25, -2.0, 3.75, 0.0],
    "reason": [None, "empty mesh", None, None, "flat"],
}

TET = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
TET_FACES = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
MESHES = {
    "id": [1, 2, 4],
    "vertices": [TET, [], [[x + 2.5, y, z] for x, y, z in TET]],
    "faces": [TET_FACES, [], TET_FACES],
    "name": ["tet", "empty", "shifted"],
}

RES = 4  # occupancy: 64 bits = 8 bytes per grid


def occupancy_bits(obj_id):
    return [(i * 7 + obj_id) % 3 == 0 for i in range(RES**3)]


def pack(bits):
    out = bytearray((len(bits) + 7) // 8)
    for i, b in enumerate(bits):
        if b:
            out[i // 8] |= 1 << (i % 8)
    return bytes(out)


OCC_IDS = [0, 10, 20]
OCCUPANCY = [pack(occupancy_bits(i)) for i in OCC_IDS]
DRES = 3
DENS_IDS = [1, 2]
DENSITY = [[i / 32 for i in range(27)], [(26 - i) / 32 for i in range(27)]]

# --- pyarrow ---------------------------------------------------------------------------------


def pa_scores():
    return pa.table(
        {
            "id": pa.array(SCORES["id"], pa.uint32()),
            "score": pa.array(SCORES["score"], pa.float64()),
            "reason": pa.array(SCORES["reason"], pa.string()),
        }
    )


def pa_meshes(large=False):
    lst = pa.large_list if large else pa.list_
    text = pa.large_string() if large else pa.string()
    return pa.table(
        {
            "id": pa.array(MESHES["id"], pa.uint32()),
            "vertices": pa.array(MESHES["vertices"], lst(pa.list_(pa.float32(), 3))),
            "faces": pa.array(MESHES["faces"], lst(pa.list_(pa.uint32(), 3))),
            "name": pa.array(MESHES["name"], text),
        }
    )


def pa_voxels(kind="fixed"):
    if kind == "density":
        col = pa.array(DENSITY, pa.list_(pa.float32(), DRES**3))
        t = pa.table({"id": pa.array(DENS_IDS, pa.uint32()), "density": col})
        return t.replace_schema_metadata({"resolution": str(DRES)})
    ty = {"fixed": pa.binary(RES**3 // 8), "binary": pa.binary(), "large": pa.large_binary()}[kind]
    t = pa.table({"id": pa.array(OCC_IDS, pa.uint32()), "occupancy": pa.array(OCCUPANCY, ty)})
    return t.replace_schema_metadata({"resolution": str(RES)})


def write_pyarrow(files):
    for codec in CODECS:
        for table, make in [("scores", pa_scores), ("meshes", pa_meshes), ("voxels", pa_voxels)]:
            name = f"pyarrow-{table}-{codec}.parquet"
            pq.write_table(make(), OUT / name, compression=codec)
            files[name] = {"table": table, "writer": "pyarrow", "codec": codec}
    layouts = [
        ("scores-plain", pa_scores(), dict(use_dictionary=False), "scores"),
        ("meshes-plain", pa_meshes(), dict(use_dictionary=False), "meshes"),
        ("meshes-rowgroups", pa_meshes(), dict(row_group_size=1), "meshes"),
        ("scores-rowgroups", pa_scores(), dict(row_group_size=2), "scores"),
        ("meshes-large", pa_meshes(large=True), {}, "meshes"),
        ("meshes-v2", pa_meshes(), dict(data_page_version="2.0"), "meshes"),
        ("meshes-bss", pa_meshes(), dict(use_dictionary=False, use_byte_stream_split=["vertices.list.element.list.element"]), "meshes"),
        ("voxels-binary", pa_voxels("binary"), {}, "voxels"),
        ("voxels-large-binary", pa_voxels("large"), {}, "voxels"),
        ("voxels-rowgroups", pa_voxels(), dict(row_group_size=1), "voxels"),
        ("density", pa_voxels("density"), {}, "density"),
        ("density-rowgroups-plain", pa_voxels("density"), dict(row_group_size=1, use_dictionary=False), "density"),
    ]
    for layout, table, options, kind in layouts:
        name = f"pyarrow-{layout}.parquet"
        pq.write_table(table, OUT / name, compression=options.pop("compression", "snappy"), **options)
        files[name] = {"table": kind, "writer": "pyarrow", "codec": "snappy", "layout": layout}

    # Nullable columns that do hold nulls: refused, naming the column and the row.
    t = pa_scores()
    t = t.set_column(1, "score", pa.array([0.5, 1.25, None, 3.75, 0.0], pa.float64()))
    pq.write_table(t, OUT / "pyarrow-scores-null.parquet")
    files["pyarrow-scores-null.parquet"] = {"table": "scores", "writer": "pyarrow", "codec": "snappy", "error": ["score", "row 2"]}
    t = pa_meshes()
    t = t.set_column(1, "vertices", pa.array([TET, None, MESHES["vertices"][2]], pa.list_(pa.list_(pa.float32(), 3))))
    pq.write_table(t, OUT / "pyarrow-meshes-null.parquet")
    files["pyarrow-meshes-null.parquet"] = {"table": "meshes", "writer": "pyarrow", "codec": "snappy", "error": ["vertices", "row 1"]}
    t = pa_meshes()
    bad = [TET, [], [[2.5, 0.0, 0.0], [3.5, None, 0.0], [2.5, 1.0, 0.0], [2.5, 0.0, 1.0]]]
    t = t.set_column(1, "vertices", pa.array(bad, pa.list_(pa.list_(pa.float32(), 3))))
    pq.write_table(t, OUT / "pyarrow-meshes-null-coordinate.parquet")
    files["pyarrow-meshes-null-coordinate.parquet"] = {"table": "meshes", "writer": "pyarrow", "codec": "snappy", "error": ["vertices", "row 2"]}
    t = pa_voxels()
    t = t.set_column(0, "id", pa.array([0, None, 20], pa.uint32()))
    pq.write_table(t, OUT / "pyarrow-voxels-null-id.parquet")
    files["pyarrow-voxels-null-id.parquet"] = {"table": "voxels", "writer": "pyarrow", "codec": "snappy", "error": ["id", "row 1"]}


# --- polars ----------------------------------------------------------------------------------


def pl_scores():
    return pl.DataFrame(
        {"id": SCORES["id"], "score": SCORES["score"], "reason": SCORES["reason"]},
        schema={"id": pl.UInt32, "score": pl.Float64, "reason": pl.String},
    )


def pl_meshes():
    return pl.DataFrame(
        MESHES,
        schema={
            "id": pl.UInt32,
            "vertices": pl.List(pl.Array(pl.Float32, 3)),
            "faces": pl.List(pl.Array(pl.UInt32, 3)),
            "name": pl.String,
        },
    )


def pl_voxels():
    return pl.DataFrame({"id": OCC_IDS, "occupancy": OCCUPANCY}, schema={"id": pl.UInt32, "occupancy": pl.Binary})


def write_polars(files):
    codecs = {"none": "uncompressed"}
    for codec in CODECS:
        for table, make in [("scores", pl_scores), ("meshes", pl_meshes), ("voxels", pl_voxels)]:
            name = f"polars-{table}-{codec}.parquet"
            meta = {"resolution": str(RES)} if table == "voxels" else None
            make().write_parquet(OUT / name, compression=codecs.get(codec, codec), metadata=meta)
            files[name] = {"table": table, "writer": "polars", "codec": codec}
    name = "polars-meshes-rowgroups.parquet"
    pl_meshes().write_parquet(OUT / name, row_group_size=1)
    files[name] = {"table": "meshes", "writer": "polars", "codec": "zstd", "layout": "meshes-rowgroups"}


# --- DuckDB ----------------------------------------------------------------------------------


def write_duckdb(files):
    con = duckdb.connect()
    s = SCORES
    rows = ", ".join(
        f"({i}, {v}, {'NULL' if r is None else repr(r)})" for i, v, r in zip(s["id"], s["score"], s["reason"])
    )
    con.sql(f"CREATE TABLE scores AS SELECT id::UINTEGER AS id, score::DOUBLE AS score, reason::VARCHAR AS reason FROM (VALUES {rows}) t(id, score, reason)")
    m = MESHES
    rows = ", ".join(f"({i}, {v}, {f}, '{n}')" for i, v, f, n in zip(m["id"], m["vertices"], m["faces"], m["name"]))
    con.sql(
        "CREATE TABLE meshes AS SELECT id::UINTEGER AS id, vertices::FLOAT[3][] AS vertices, "
        f"faces::UINTEGER[3][] AS faces, name::VARCHAR AS name FROM (VALUES {rows}) t(id, vertices, faces, name)"
    )
    rows = ", ".join(f"({i}, from_hex('{b.hex()}'))" for i, b in zip(OCC_IDS, OCCUPANCY))
    con.sql(f"CREATE TABLE voxels AS SELECT id::UINTEGER AS id, occupancy FROM (VALUES {rows}) t(id, occupancy)")
    for codec in CODECS:
        for table in ["scores", "meshes", "voxels"]:
            name = f"duckdb-{table}-{codec}.parquet"
            meta = f", KV_METADATA {{resolution: '{RES}'}}" if table == "voxels" else ""
            c = "uncompressed" if codec == "none" else codec
            con.sql(f"COPY (SELECT * FROM {table} ORDER BY id) TO '{OUT / name}' (FORMAT parquet, COMPRESSION {c}{meta})")
            files[name] = {"table": table, "writer": "duckdb", "codec": codec}
    name = "duckdb-meshes-rowgroups.parquet"
    con.sql(f"COPY (SELECT * FROM meshes ORDER BY id) TO '{OUT / name}' (FORMAT parquet, ROW_GROUP_SIZE 1)")
    files[name] = {"table": "meshes", "writer": "duckdb", "codec": "snappy", "layout": "meshes-rowgroups"}


# --- fastparquet: the deprecated LZ4 codec id ------------------------------------------------


def hadoop_lz4(data, **_):
    """Hadoop's BlockCompressorStream framing of one block: big-endian uncompressed length,
    big-endian compressed length, the raw LZ4 block (what parquet-mr and Spark write)."""
    block = bytes(cramjam.lz4.compress_block(bytes(data), store_size=False))
    return struct.pack(">II", len(data), len(block)) + block


def write_fastparquet(files):
    df = pd.DataFrame(
        {
            "id": pd.array(SCORES["id"], dtype="uint32"),
            "score": pd.array(SCORES["score"], dtype="float64"),
        }
    )
    name = "fastparquet-scores-lz4-raw-block.parquet"
    fastparquet.write(str(OUT / name), df, compression="LZ4", write_index=False)
    files[name] = {"table": "scores", "writer": "fastparquet", "codec": "lz4 (deprecated id, bare block)", "columns": ["id", "score"]}
    saved = fastparquet.compression.compressions["LZ4"]
    fastparquet.compression.compressions["LZ4"] = hadoop_lz4
    try:
        name = "fastparquet-scores-lz4-hadoop.parquet"
        fastparquet.write(str(OUT / name), df, compression="LZ4", write_index=False)
        files[name] = {"table": "scores", "writer": "fastparquet", "codec": "lz4 (deprecated id, Hadoop framing)", "columns": ["id", "score"]}
    finally:
        fastparquet.compression.compressions["LZ4"] = saved


def codec_of(path):
    """The codec names as stored in the footer, per column chunk (DuckDB reports the thrift
    name, where pyarrow calls LZ4 and LZ4_RAW both LZ4)."""
    rows = duckdb.sql(f"SELECT DISTINCT compression FROM parquet_metadata('{path}') ORDER BY 1").fetchall()
    return [r[0] for r in rows]


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    for old in OUT.glob("*.parquet"):
        old.unlink()
    files = {}
    write_pyarrow(files)
    write_polars(files)
    write_duckdb(files)
    write_fastparquet(files)
    for name, info in files.items():
        info["stored_codecs"] = codec_of(OUT / name)
    expected = {
        "versions": {
            "pyarrow": pa.__version__,
            "polars": pl.__version__,
            "duckdb": duckdb.__version__,
            "fastparquet": fastparquet.__version__,
        },
        "scores": SCORES,
        "meshes": MESHES,
        "voxels": {"resolution": RES, "id": OCC_IDS, "occupancy_hex": [b.hex() for b in OCCUPANCY]},
        "density": {"resolution": DRES, "id": DENS_IDS, "density": DENSITY},
        "files": dict(sorted(files.items())),
    }
    (OUT / "expected.json").write_text(json.dumps(expected, indent=1) + "\n")
    print(f"{len(files)} files in {OUT}")


if __name__ == "__main__":
    main()
