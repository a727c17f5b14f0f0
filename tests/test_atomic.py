"""pamae.common.atomic: what a published output looks like (permissions), and `shared` writers."""

from __future__ import annotations

import os
import stat

from pamae.common.atomic import atomic_directory, atomic_file


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_outputs_get_the_permissions_of_a_plain_write(tmp_path):
    """mkstemp/mkdtemp make 0600/0700 temporaries; published outputs follow the umask instead,
    so other users of a shared results directory can read them."""
    old = os.umask(0o022)
    try:
        with atomic_file(tmp_path / "table.csv") as tmp:
            tmp.write_text("a\n1\n")
        with atomic_directory(tmp_path / "store", False, lambda p: True, "a store") as tmp:
            (tmp / "x").write_text("x")
        os.umask(0o077)
        with atomic_file(tmp_path / "private.csv") as tmp:
            tmp.write_text("a\n")
    finally:
        os.umask(old)
    assert mode(tmp_path / "table.csv") == 0o644
    assert mode(tmp_path / "store") == 0o755
    assert mode(tmp_path / "private.csv") == 0o600


def test_a_shared_writer_leaves_the_other_writers_temporaries_alone(tmp_path):
    target = tmp_path / "cache.pt"
    other = tmp_path / ".cache.pt.another-writer"
    other.write_text("being written")
    with atomic_file(target, overwrite=True, shared=True) as tmp:
        tmp.write_text("mine")
    assert other.exists() and target.read_text() == "mine"
    with atomic_file(target, overwrite=True) as tmp:  # not shared: a killed writer's leftovers go
        tmp.write_text("again")
    assert not other.exists() and target.read_text() == "again"
