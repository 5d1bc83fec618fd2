"""Read a published dataset folder as a user of the Hub would: ``datasets``, DuckDB and Polars, no project code.

    python -I read_published.py FOLDER

Prints one JSON document: the rows per split by each reader, and checks of the decoded arrays. Exits 1 when any
``mobjaverse`` module was imported along the way.
"""

import glob
import json
import os
import sys

import duckdb
import numpy as np
import polars as pl
from datasets import load_dataset

folder = sys.argv[1]
out = {"datasets": {}, "duckdb": {}, "polars": {}, "unit_quaternions": True, "clip_ids": []}
ds = load_dataset(folder)  # the card's configs name the split files
for split, table in ds.items():
    out["datasets"][split] = table.num_rows
    for row in table:
        t, j = row["num_frames"], row["num_joints"]
        rot = np.frombuffer(row["rotations"], dtype="<f4").reshape(t, j, 4)
        off = np.frombuffer(row["offsets"], dtype="<f4").reshape(t, j, 3)
        ok = np.isfinite(off).all() and np.allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-3)
        out["unit_quaternions"] = bool(out["unit_quaternions"] and ok and len(row["parents"]) == j)
        out["clip_ids"].append(row["clip_id"])
for path in sorted(glob.glob(os.path.join(folder, "data", "*.parquet"))):
    split = os.path.basename(path).split("-")[0]
    n = duckdb.sql(f"SELECT count(*) FROM read_parquet('{path}')").fetchall()[0][0]
    out["duckdb"][split] = out["duckdb"].get(split, 0) + int(n)
    out["polars"][split] = out["polars"].get(split, 0) + pl.read_parquet(path).height
leaked = sorted(m for m in sys.modules if m.split(".")[0].startswith("mobjaverse") or m.startswith("topocap"))
out["project_modules"] = leaked
print(json.dumps(out))
sys.exit(1 if leaked else 0)
