"""The sha256 of a Parquet table's values, recorded in its key-value metadata when pamae writes
it and verified by every reader, so a table damaged on disk is refused instead of being read
as other numbers (docs/data_format.md, Checksums). One writer and one reader for every kind.

    write_table(frame, tmp, step)        the writer's one call: step, digest, pq.write_table
    table = with_content(table)          records CONTENT_KEY (what write_table does)
    verify_content(table, path)          after reading: refuses values that differ from it
    read_verified(path)                  both of the reader's steps, errors naming the file
    read_table(path)                     pq.read_table, errors naming the file (no digest to check)

A table without the digest (written by a pamae before its kind carried one) is read with a
warning, once per file and process, that says which step to rerun to add it.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from pamae.common.atomic import STEP_KEY, with_step

if TYPE_CHECKING:
    import pandas as pd

CONTENT_KEY = b"pamae.content_sha256"  # Parquet key-value metadata: sha256 of the values
_warned: set[str] = set()


class TableError(ValueError):
    """A Parquet table that cannot be read or whose values are not those it was written with."""


def is_large_bytes(kind: pa.DataType) -> bool:
    return pa.types.is_large_string(kind) or pa.types.is_large_binary(kind)


def feed_array(digest, name: str, array: pa.Array) -> None:
    """Add the values of one column to a hash: name, dtype, length and bytes; list columns
    flattened (variable ones with their lengths), strings with their lengths, nulls as a
    validity mask. Columns without nulls of numbers or fixed-size lists hash as they always
    did, so the digests of older label files and store fingerprints still match."""
    if array.null_count:
        digest.update(f"{name}:valid:{len(array)};".encode())
        digest.update(np.asarray(array.is_valid()).tobytes())
        array = pc.drop_null(array)
    kind = array.type
    if pa.types.is_null(kind):
        digest.update(f"{name}:null:{len(array)};".encode())
    elif pa.types.is_fixed_size_list(kind):
        feed_array(digest, name, array.flatten())
    elif pa.types.is_list(kind) or pa.types.is_large_list(kind):
        lengths = pc.list_value_length(array).to_numpy(zero_copy_only=False).astype(np.int64)
        digest.update(f"{name}:lengths:{len(lengths)};".encode())
        digest.update(lengths.tobytes())
        feed_array(digest, name, array.flatten())
    elif pa.types.is_string(kind) or pa.types.is_binary(kind) or is_large_bytes(kind):
        # as bytes: a damaged string need not be UTF-8, and must not fail before the check
        items = array.cast(pa.large_binary() if is_large_bytes(kind) else pa.binary()).to_pylist()
        digest.update(f"{name}:bytes:{len(items)};".encode())
        digest.update(np.array([len(item) for item in items], dtype=np.int64).tobytes())
        digest.update(b"".join(items))
    else:
        values = np.ascontiguousarray(array.to_numpy(zero_copy_only=False))
        if values.dtype == object:  # its bytes would be pointers, not values
            raise TypeError(f"column {name} of type {kind} has no digest")
        digest.update(f"{name}:{values.dtype.str}:{len(values)};".encode())
        digest.update(values.tobytes())


def feed_columns(digest, table: pa.Table, columns) -> None:
    """Add the values of `columns` of `table` to a hash (feed_array, one column after another)."""
    for key in columns:
        feed_array(digest, key, table.column(key).combine_chunks())


def table_digest(table: pa.Table) -> str:
    """sha256 of every column's values (what CONTENT_KEY records); the metadata is not hashed."""
    digest = hashlib.sha256()
    feed_columns(digest, table, table.column_names)
    return digest.hexdigest()


def with_content(table: pa.Table) -> pa.Table:
    """`table` with the digest of its values in its schema metadata (see verify_content)."""
    return table.replace_schema_metadata(
        {**(table.schema.metadata or {}), CONTENT_KEY: table_digest(table).encode()}
    )


def write_table(table: pa.Table | pd.DataFrame, path: Path, step: str) -> None:
    """Write `table` (a pyarrow Table or a pandas DataFrame, its index dropped) to the Parquet
    file `path`, usually an atomic writer's temporary, recording the digest of its values and
    the pamae `step` that wrote it (what --overwrite may replace, which step to rerun)."""
    if not isinstance(table, pa.Table):
        table = pa.Table.from_pandas(table, preserve_index=False)
    pq.write_table(with_step(with_content(table), step), path)


def rerun_hint(metadata: dict) -> str:
    step = metadata.get(STEP_KEY)
    return f"`pamae {step.decode()}`" if step is not None else "the pamae step that wrote it"


def verify_content(table: pa.Table, path: Path, error: type[Exception] = TableError) -> None:
    """Refuse (raise `error`, naming `path`) a table read from `path` whose values differ from
    the digest it recorded; warn once about a table that recorded none."""
    metadata = table.schema.metadata or {}
    recorded = metadata.get(CONTENT_KEY)
    if recorded is None:
        if str(path) not in _warned:
            _warned.add(str(path))
            print(
                f"pamae: warning: {path} records no checksum of its values (written by an older "
                f"pamae), so it is read unverified; rerun {rerun_hint(metadata)} to add one",
                file=sys.stderr,
            )
        return
    found = table_digest(table)
    if found != recorded.decode():
        raise error(
            f"{path} is damaged: the sha256 of its values is {found[:16]}..., it recorded "
            f"{recorded.decode()[:16]}... when it was written; run {rerun_hint(metadata)} again"
        )


def read_table(path: Path, columns: list[str] | None = None, error: type[Exception] = TableError) -> pa.Table:
    """pq.read_table with the file named in the error (pyarrow's own says '<Buffer>')."""
    try:
        return pq.read_table(path, columns=columns)
    except (pa.ArrowException, OSError) as err:
        raise error(f"{path} is not a readable Parquet file: {err}") from None


def read_verified(
    path: Path, columns: list[str] | None = None, error: type[Exception] = TableError
) -> pa.Table:
    """The table in the Parquet file `path` (only `columns`, when given: every column is read
    to verify it), verified (verify_content); a directory, unreadable or damaged: `error`
    naming the file."""
    path = Path(path)
    if path.is_dir():
        raise error(f"{path} is a directory; give the path of a Parquet file")
    if not path.is_file():
        raise FileNotFoundError(f"table {path} does not exist")
    table = read_table(path, error=error)
    verify_content(table, path, error)
    return table.select(columns) if columns is not None else table
