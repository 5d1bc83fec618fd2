"""Array dtypes and shapes, categories and split names are stated once, in ``schemas``."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

import mobjaverse_schemas
from mobjaverse import records, synthetic
from mobjaverse_schemas import arrays


def test_every_binary_column_has_its_dtype_and_shape_in_the_schema():
    cols = mobjaverse_schemas.array_columns()
    for table, schema in mobjaverse_schemas.SCHEMAS.items():
        for f in schema:
            if f.type == pa.binary():
                assert f.name in cols, f"{table}.{f.name} has no dtype/shape metadata"
    assert records.ARRAY_COLUMNS == cols
    assert cols["rotations"] == ("float32", ("num_frames", "num_joints", "4"))
    assert cols["skin_joints"] == ("int32", ("num_vertices", "skin_influences"))


def test_shapes_follow_the_metadata():
    clip = synthetic.make_clip(0, 5, 7)
    row = records.clip_to_row(clip)
    for col in ("rotations", "offsets", "rest_positions", "joint_skin_weight"):
        a = records.decode_array(row, col)
        dtype, dims = records.ARRAY_COLUMNS[col]
        assert a.dtype == np.dtype(dtype)
        assert a.shape == tuple(int(d) if d.isdigit() else row[d] for d in dims)


def test_unknown_shape_symbol_is_refused(monkeypatch):
    bad = pa.schema([pa.field("x", pa.binary(), metadata={"dtype": "float32", "shape": "Q,3"})])
    monkeypatch.setattr(mobjaverse_schemas.tables, "SCHEMAS", {"bad": bad})
    with pytest.raises(ValueError, match="unknown shape symbol 'Q'"):
        arrays.array_columns()


def test_categories_and_splits_come_from_schemas():
    assert len(mobjaverse_schemas.CATEGORIES) == 8
    assert mobjaverse_schemas.SPLITS == ("train", "val_seen", "val_unseen")
    from mobjaverse_pipelines.stages import categories, split

    assert categories.CATEGORIES is mobjaverse_schemas.CATEGORIES
    assert {split.TRAIN, split.VAL_SEEN, split.VAL_UNSEEN} == set(mobjaverse_schemas.SPLITS)
