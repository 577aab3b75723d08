"""The one way norml writes files and directories atomically."""

import pytest

from norml.fsutil import write_bytes_atomic, write_dir_atomic, write_text_atomic


class Crash(Exception):
    pass


def test_atomic_file_writes_replace_the_file_and_leave_no_temporary(tmp_path):
    path = tmp_path / "a.json"
    write_text_atomic(path, "old\n")
    write_bytes_atomic(path, b"new\n", sync_dir=True)
    assert path.read_bytes() == b"new\n"
    write_text_atomic(path, "\u00e9\n")  # UTF-8 whatever the locale
    assert path.read_bytes() == "\u00e9\n".encode()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_atomic_directory_writes_replace_the_directory_whole(tmp_path):
    out = tmp_path / "policy"
    write_dir_atomic(out, {"a.npz": b"1", "b.json": b"2"})
    write_dir_atomic(out, {"b.json": b"3"})
    assert {p.name: p.read_bytes() for p in out.iterdir()} == {"b.json": b"3"}  # nothing of the old one left
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy"]


def test_a_crash_while_writing_a_directory_keeps_the_old_one(tmp_path):
    out = tmp_path / "policy"
    write_dir_atomic(out, {"a.npz": b"1", "b.json": b"2"})

    def dying_write(path, data):
        if path.name == "b.json":
            path.write_bytes(data[:1])
            raise Crash
        path.write_bytes(data)

    with pytest.raises(Crash):
        write_dir_atomic(out, {"a.npz": b"new", "b.json": b"new"}, write=dying_write)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == {"a.npz": b"1", "b.json": b"2"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy"]
