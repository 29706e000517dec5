"""Read a Rerun recording (``.rrd``) back in Python: one table per entity.

rerun-sdk 0.47 has no ``rr.dataframe``; its file reader is
``rerun.chunk.RrdReader``, whose chunks (pieces of one entity's rows, each
with its own columns) convert to pyarrow record batches.  :func:`read_rrd`
joins an entity's chunks into one ``pyarrow.Table`` of every row logged at it,
in log order: a column per timeline (``step``, ``sim_time``, ``log_time``;
null on static rows), a column per component (``Scalars:scalars``,
``Transform3D:translation``, ``TextLog:text`` ...; null where a row does not
hold it) and ``rerun.controls.RowId``.  :func:`rows` picks the values of one
column in the order of a timeline, as Rerun's viewer reads them; the entity
layout of mjmarl's recordings is in :mod:`mjmarl.viz.rerun_rec`.
"""

from __future__ import annotations

import os

ROW_ID = "rerun.controls.RowId"


def read_rrd(path: str | os.PathLike, entities=None) -> dict:
    """``{entity path: pyarrow.Table}`` of the recording at ``path`` (see the module docs).

    ``entities`` (optional): only these entity paths (``"/events"``, ...).
    Entity paths start with ``/``; blueprints are not read (``RrdReader(path).blueprints()``).
    """
    import pyarrow as pa

    from mjmarl.viz.rerun_rec import import_rerun

    import_rerun()
    from rerun.chunk import RrdReader

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no such recording: {path!r}")
    wanted = None if entities is None else set(entities)
    batches: dict[str, list] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        if wanted is None or chunk.entity_path in wanted:
            batches.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return {entity: _join(pa, rbs) for entity, rbs in batches.items()}


def _join(pa, batches):
    """One table of record batches with different columns (missing ones null)."""
    types: dict = {}
    for rb in batches:
        for field in rb.schema:
            types.setdefault(field.name, field.type)
    schema = pa.schema([pa.field(n, t) for n, t in types.items()])
    tables = []
    for rb in batches:
        cols = []
        for name, typ in types.items():
            if name in rb.schema.names:
                col = rb.column(name)
                cols.append(col if col.type == typ else col.cast(typ))
            else:
                cols.append(pa.nulls(rb.num_rows, typ))
        tables.append(pa.Table.from_arrays(cols, schema=schema))
    table = pa.concat_tables(tables)
    ids = table.column(ROW_ID).to_pylist()  # row ids grow in log order
    return table.take(sorted(range(len(ids)), key=ids.__getitem__))


def rows(table, column: str, index: str = "step") -> tuple[list, list]:
    """``(index values, values)`` of the rows of ``table`` that hold ``column``.

    Ordered by the ``index`` timeline (static rows, index None, first), rows of
    one index value in log order: the last row at or before a time is the
    value there (Rerun's latest-at).  Values come as Python objects (a
    component's row is a list of its instances); durations and timestamps as
    int nanoseconds.  A column the entity never logged gives two empty lists.
    """
    import pyarrow as pa

    if table is None or column not in table.column_names:
        return [], []
    names = table.column_names

    def pylist(name):
        col = table.column(name)
        if pa.types.is_duration(col.type) or pa.types.is_timestamp(col.type):
            col = col.cast(pa.int64())
        return col.to_pylist()

    vals = pylist(column)
    idx = pylist(index) if index in names else [None] * len(vals)
    found = [(k, i, v) for k, (i, v) in enumerate(zip(idx, vals, strict=True)) if v is not None]
    found.sort(key=lambda x: (x[1] is not None, x[1] if x[1] is not None else 0, x[0]))
    return [f[1] for f in found], [f[2] for f in found]
