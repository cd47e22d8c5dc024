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


def test_lock_excludes_the_engines_output_lock(tmp_path):
    """The class is general enough for engine.run's output lock (the same flock)."""
    from cropheight_jax.engine.run import OutputLock
    with OutputLock(str(tmp_path)):
        with pytest.raises(OutputError, match="another run"):
            with FileLock(tmp_path / ".lock", wait=False, busy=lambda: OutputError(
                    "another run is writing into this output directory", file=str(tmp_path))):
                pass
    with FileLock(tmp_path / ".lock", wait=False, write_pid=True):
        with pytest.raises(OutputError, match="another run"):
            with OutputLock(str(tmp_path)):
                pass


def test_output_lock_is_a_drop_in_for_the_engines(tmp_path):
    """``output_lock(out)`` refuses with OutputLock's message and leaves what it leaves."""
    from cropheight_jax.engine.run import OutputLock
    from cropheight_jax.io.atomic import output_lock
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    msgs = []
    for make_first, make_second in ((OutputLock, OutputLock), (output_lock, output_lock),
                                    (OutputLock, output_lock), (output_lock, OutputLock)):
        with make_first(str(a)):
            with pytest.raises(OutputError) as e:
                with make_second(str(a)):
                    pass
            msgs.append(str(e.value))
    assert len(set(msgs)) == 1 and "another run is writing" in msgs[0]
    with OutputLock(str(a)):
        pass
    with output_lock(str(b)):
        pass
    assert (a / ".lock").read_text() == (b / ".lock").read_text() == f"{os.getpid()}\n"
    assert (stat.S_IMODE((a / ".lock").stat().st_mode)
            == stat.S_IMODE((b / ".lock").stat().st_mode))
    with pytest.raises(OutputError) as e1:
        with OutputLock(str(tmp_path / "missing")):
            pass
    with pytest.raises(OutputError) as e2:
        with output_lock(str(tmp_path / "missing")):
            pass
    assert str(e1.value) == str(e2.value)
