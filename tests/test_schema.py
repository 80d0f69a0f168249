"""Table schemas: columns added after a table's first release."""

from __future__ import annotations

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from signscale import schema


def _older_signs(tmp_path, drop=()):
    """A signs table as an earlier version wrote it: without the columns added later."""
    row = {"image": "a.jpg", "sign_id": "s-0", "basis": "parts:arrow", "status": "ok", "board_width_m": 3.0}
    t = schema.to_table([row], "signs")
    t = t.drop_columns(sorted(schema.ADDED_LATER["signs"]) + list(drop))
    p = tmp_path / "signs.parquet"
    pq.write_table(t, p)
    return p


def test_a_table_written_before_columns_were_added_reads_them_as_null(tmp_path):
    t = schema.read_table(_older_signs(tmp_path), "signs")
    assert t.schema.names == schema.schema_of("signs").names
    row = t.to_pylist()[0]
    assert row["board_width_m"] == 3.0 and row["arm_length_m"] is None and row["column_height_lo_m"] is None


def test_a_column_of_the_first_release_is_still_required(tmp_path):
    with pytest.raises(schema.SchemaError, match="column 'board_height_m': missing"):
        schema.read_table(_older_signs(tmp_path, drop=["board_height_m"]), "signs")
    parts = schema.to_table([{"sign_id": "s-0", "part_id": "p", "part": "arm", "source": "detected"}], "parts")
    with pytest.raises(schema.SchemaError, match="column 'length_m': missing"):
        schema.validate(parts.drop_columns(["length_m"]), "parts")
    assert pa.types.is_float64(schema.schema_of("signs").field("arm_length_m").type)
