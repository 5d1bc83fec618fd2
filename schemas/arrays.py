"""Dtype and shape of every array column, read from the schemas' field metadata (the one place they live).

A binary column's field carries ``dtype`` (``float32``, ``int32``) and ``shape``, a comma-separated list of
sizes and symbols; each symbol names the scalar column that holds that size in the same row.
"""

from __future__ import annotations

#: shape symbol -> scalar column with the size
SHAPE_SYMBOLS = {
    "T": "num_frames",
    "J": "num_joints",
    "N": "num_vertices",
    "F": "num_faces",
    "K": "skin_influences",
    "P": "num_tokens",
    "C": "dim",
}


def array_columns() -> dict[str, tuple[str, tuple[str, ...]]]:
    """``column -> (dtype, dims)`` over every table, dims as digits or the scalar column names of the sizes.

    Raises:
        ValueError: two tables give one column name different dtypes or shapes, or a shape uses an unknown
            symbol.
    """
    from .tables import SCHEMAS

    out: dict[str, tuple[str, tuple[str, ...]]] = {}
    for table, schema in SCHEMAS.items():
        for f in schema:
            meta = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
            if "dtype" not in meta:
                continue
            dims = []
            for d in meta.get("shape", "").split(","):
                d = d.strip()
                if not d.isdigit() and d not in SHAPE_SYMBOLS:
                    raise ValueError(f"{table}.{f.name}: unknown shape symbol {d!r}")
                dims.append(d if d.isdigit() else SHAPE_SYMBOLS[d])
            spec = (meta["dtype"], tuple(dims))
            if out.setdefault(f.name, spec) != spec:
                raise ValueError(f"{table}.{f.name}: {spec} differs from another table's {out[f.name]}")
    return out
