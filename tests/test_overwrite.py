"""Writers that lose nothing: --overwrite replaces only what pamae wrote, never the working
directory or home; two writers of one output cannot both succeed; a killed writer's
temporaries are cleaned by the next one."""

from pathlib import Path

import pytest

from pamae.common.atomic import atomic_file, check_replaceable
from pamae.data.collect import collect
from pamae.data.store import is_store
from pamae.data.store_write import atomic_directory


def test_a_file_published_meanwhile_by_another_writer_is_left_as_it_is(tmp_path):
    out = tmp_path / "table.csv"
    with pytest.raises(FileExistsError, match="written by another process meanwhile"):
        with atomic_file(out) as tmp:
            tmp.write_text("mine")
            out.write_text("theirs")  # the other writer finishes first
    assert out.read_text() == "theirs"
    assert list(tmp_path.iterdir()) == [out]  # and no temporary is left behind


def test_a_directory_published_meanwhile_is_left_as_it_is(tmp_path):
    out = tmp_path / "store"
    with pytest.raises(FileExistsError, match="written by another process meanwhile"):
        with atomic_directory(out) as tmp:
            (tmp / "mine").write_text("x")
            out.mkdir()
            (out / "theirs").write_text("y")
    assert [p.name for p in out.iterdir()] == ["theirs"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["store"]


def test_a_killed_writers_temporaries_are_removed_by_the_next(tmp_path):
    stale_file, stale_dir = tmp_path / ".fig.png.k2j3", tmp_path / ".fig.png.x9"
    stale_file.write_text("half")
    stale_dir.mkdir()
    other = tmp_path / ".other.png.k2j3"
    other.write_text("not ours")
    with atomic_file(tmp_path / "fig.png") as tmp:
        tmp.write_text("done")
    assert (tmp_path / "fig.png").read_text() == "done"
    assert not stale_file.exists() and not stale_dir.exists() and other.exists()


def store_like(path: Path) -> Path:
    (path / "meta").mkdir(parents=True)
    (path / "meta" / "info.json").write_text('{"codebase_version": "v3.0"}')
    return path


@pytest.mark.parametrize("where", ["cwd", "parent", "home"])
def test_overwrite_never_replaces_the_working_directory_its_parents_or_home(tmp_path, monkeypatch, where):
    work = tmp_path / "a" / "b"
    store_like(work)
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(tmp_path / "a"))
    target = {"cwd": Path("."), "parent": Path(".."), "home": tmp_path / "a"}[where]
    with pytest.raises(ValueError, match="refuses to replace .*working directory, a parent of it, or home"):
        check_replaceable(target, lambda path: True, "anything")


def test_overwrite_replaces_a_store_and_refuses_a_directory_it_does_not_recognize(tmp_path):
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    with pytest.raises(ValueError, match="notes: it is not a store written by pamae"):
        with atomic_directory(mine, overwrite=True) as tmp:
            (tmp / "x").write_text("x")
    assert (mine / "thesis.tex").read_text() == "years of work"
    store = store_like(tmp_path / "store")
    assert is_store(store) and not is_store(mine)
    with atomic_directory(store, overwrite=True) as tmp:
        (tmp / "new").write_text("x")
    assert [p.name for p in store.iterdir()] == ["new"]


def test_collect_refuses_an_unrecognized_out_before_collecting(tmp_path):
    mine = tmp_path / "data"
    mine.mkdir()
    (mine / "keep.txt").write_text("x")
    with pytest.raises(ValueError, match="not a demo store written by pamae"):
        collect("drawer_cycle", episodes=1, seed=0, out=mine, overwrite=True, show_progress=False)
    assert (mine / "keep.txt").read_text() == "x"
    with pytest.raises(ValueError, match=r"--max-attempts \(0\) is smaller than --episodes \(1\)"):
        collect("drawer_cycle", episodes=1, seed=0, out=tmp_path / "new", max_attempts=0, show_progress=False)
