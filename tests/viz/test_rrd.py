"""mjmarl.viz.rrd: a recording read back as one table per entity."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr

from mjmarl.viz.rrd import ROW_ID, read_rrd, rows


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Static and temporal rows, two archetypes at one entity, columns sent late."""
    path = tmp_path_factory.mktemp("rrd") / "r.rrd"
    rec = rr.RecordingStream("mjmarl-test-rrd")
    rec.save(str(path))
    rec.log("doc", rr.TextDocument("hello"), static=True)
    rec.log("thing", rr.Points3D([[0, 0, 0]]), static=True)
    for step in (0, 1, 2):
        rec.set_time("step", sequence=step)
        rec.set_time("sim_time", duration=0.5 * step)
        rec.log("events", rr.TextLog(f"at {step}"))
        if step == 1:
            rec.log("thing", rr.Points3D([[1, 2, 3]]))
            rec.log("thing", rr.Boxes3D(half_sizes=[[1, 1, 1]]))
        if step == 2:
            rec.log("events", rr.TextLog("second at 2"))
    # scalars sent as columns after the rows above, for steps 3..0 (out of order)
    steps = np.array([3, 2, 1, 0])
    rec.send_columns(
        "value",
        indexes=[rr.TimeColumn("step", sequence=steps)],
        columns=rr.Scalars.columns(scalars=steps * 10.0),
    )
    rec.flush()
    rec.disconnect()
    return path


def test_one_table_per_entity_with_every_column(recording):
    rec = read_rrd(recording)
    assert {"/doc", "/thing", "/events", "/value"} <= set(rec)
    thing = rec["/thing"]
    assert isinstance(thing, pa.Table)
    for col in (ROW_ID, "step", "sim_time", "Points3D:positions", "Boxes3D:half_sizes"):
        assert col in thing.column_names, col
    assert thing.num_rows == 3  # the static row and the two of step 1
    # the static row has no step; a row holds only the components logged with it
    assert thing.column("step").to_pylist() == [None, 1, 1]
    assert thing.column("Boxes3D:half_sizes").to_pylist()[:2] == [None, None]
    ids = thing.column(ROW_ID).to_pylist()
    assert ids == sorted(ids)  # log order


def test_rows_orders_by_the_timeline_and_converts_durations(recording):
    rec = read_rrd(recording)
    steps, texts = rows(rec["/events"], "TextLog:text")
    assert steps == [0, 1, 2, 2]
    assert [t[0] for t in texts] == ["at 0", "at 1", "at 2", "second at 2"]
    sim, ns = rows(rec["/events"], "sim_time")
    assert ns == [0, 500_000_000, 1_000_000_000, 1_000_000_000] and sim == steps
    steps, vals = rows(rec["/value"], "Scalars:scalars")
    assert steps == [0, 1, 2, 3] and [v[0] for v in vals] == [0.0, 10.0, 20.0, 30.0]
    steps, pts = rows(rec["/thing"], "Points3D:positions")
    assert steps == [None, 1] and np.allclose(pts[1], [[1, 2, 3]])
    assert rows(rec["/doc"], "TextDocument:text")[1] == [["hello"]]
    assert rows(rec["/doc"], "Scalars:scalars") == ([], [])
    assert rows(None, "Scalars:scalars") == ([], [])


def test_entities_filter_and_a_missing_file(recording, tmp_path):
    assert set(read_rrd(recording, entities=["/value"])) == {"/value"}
    with pytest.raises(FileNotFoundError, match="no such recording"):
        read_rrd(tmp_path / "missing.rrd")
