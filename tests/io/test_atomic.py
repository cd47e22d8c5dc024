"""cropheight_jax.io.atomic: atomic replacement and the flock-based lock."""
import os
import pathlib
import stat
import threading
import time

import pytest

from cropheight_jax.errors import CropHeightError, OutputError
from cropheight_jax.io.atomic import (FileLock, atomic_path, default_mode, replace_into,
                                      temp_beside, write_bytes_atomic)


def test_atomic_path_writes_whole_file_with_the_usual_mode(tmp_path):
    final = tmp_path / "out.csv"
    write_bytes_atomic(str(final), b"a,b\n")
    assert final.read_bytes() == b"a,b\n"
    assert stat.S_IMODE(final.stat().st_mode) == default_mode()
    assert sorted(os.listdir(tmp_path)) == ["out.csv"]


def test_atomic_path_failure_leaves_the_old_file(tmp_path):
    final = tmp_path / "out.json"
    final.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(str(final)) as tmp:
            pathlib.Path(tmp).write_bytes(b"half")
            raise RuntimeError("boom")
    assert final.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["out.json"]
    with pytest.raises(OutputError, match="cannot write output"):
        with atomic_path(str(final)) as tmp:
            raise OSError(5, "Input/output error")
    assert final.read_bytes() == b"old"
    with pytest.raises(OutputError, match="cannot write here"):
        with atomic_path(str(tmp_path / "missing" / "x.json")):
            pass


def test_replace_into_exclusive_never_clobbers(tmp_path):
    final = tmp_path / "field.h5"
    with temp_beside(str(final), suffix=".ingest.tmp") as tmp:
        pathlib.Path(tmp).write_bytes(b"new")
        replace_into(tmp, str(final), exclusive=True)
    assert final.read_bytes() == b"new"
    with temp_beside(str(final), suffix=".ingest.tmp") as tmp:
        pathlib.Path(tmp).write_bytes(b"newer")
        with pytest.raises(FileExistsError):
            replace_into(tmp, str(final), exclusive=True)
    assert final.read_bytes() == b"new"
    assert sorted(os.listdir(tmp_path)) == ["field.h5"]        # the temporary is gone


def test_lock_refuses_when_held_and_records_the_pid(tmp_path):
    path = tmp_path / ".lock"
    busy = lambda: OutputError("held", file=str(tmp_path))      # noqa: E731
    with FileLock(path, wait=False, write_pid=True, busy=busy) as a:
        assert a.held and path.read_text() == f"{os.getpid()}\n"
        with pytest.raises(OutputError, match="held"):
            with FileLock(path, wait=False, busy=busy):
                pass
    assert path.exists()                                        # kept (remove=False)
    with FileLock(path, wait=False):                            # free again
        pass


def test_lock_waits_says_so_once_and_removes_its_file(tmp_path):
    path = tmp_path / ".f.h5.ingest-lock"
    said, order = [], []
    first = FileLock(path, remove=True)
    first.__enter__()

    def second():
        with FileLock(path, remove=True, on_wait=lambda: said.append(1)):
            order.append("second")
    t = threading.Thread(target=second)
    t.start()
    time.sleep(0.3)
    order.append("first")
    first.__exit__(None, None, None)
    t.join(10)
    assert order == ["first", "second"] and said == [1]
    assert not path.exists()


def test_lock_file_that_cannot_be_created_is_one_line(tmp_path):
    with pytest.raises(CropHeightError, match="cannot create the lock file"):
        with FileLock(tmp_path / "missing" / ".lock"):
            pass


def test_output_lock_refuses_a_second_run_in_one_line(tmp_path):
    """The engine's output lock (``OUT/.lock``): a second holder, or a FileLock on the same
    file, is refused at once with one line naming the directory; the pid is written in."""
    from cropheight_jax.io.atomic import output_lock
    with output_lock(str(tmp_path)):
        with pytest.raises(OutputError, match="another run is writing") as e:
            with output_lock(str(tmp_path)):
                pass
        assert str(tmp_path) in str(e.value) and "\n" not in str(e.value)
        with pytest.raises(OutputError, match="another run"):
            with FileLock(tmp_path / ".lock", wait=False, busy=lambda: OutputError(
                    "another run is writing into this output directory", file=str(tmp_path))):
                pass
    with FileLock(tmp_path / ".lock", wait=False, write_pid=True):
        with pytest.raises(OutputError, match="another run"):
            with output_lock(str(tmp_path)):
                pass
    with output_lock(str(tmp_path)):
        pass
    assert (tmp_path / ".lock").read_text() == f"{os.getpid()}\n"
    with pytest.raises(OutputError, match="cannot lock the output directory"):
        with output_lock(str(tmp_path / "missing")):
            pass
