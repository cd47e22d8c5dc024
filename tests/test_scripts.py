"""Every script under scripts/ runs its command only as the main program.

Dask's local worker processes (``process_season.py --workers N``) start by
multiprocessing's spawn, which re-imports the parent's main script under the name
``__mp_main__``; a script that called ``main()`` at import then ran a second
command inside each worker ("Nanny failed to start")."""
import pathlib
import runpy

import pytest

SCRIPTS = sorted((pathlib.Path(__file__).parents[1] / "scripts").glob("*.py"))


def test_there_are_scripts():
    assert {"process_season.py", "bench.py", "depth_accuracy.py"} <= {p.name for p in SCRIPTS}


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: p.name)
def test_script_does_nothing_when_imported_by_a_worker(path, capsys, monkeypatch):
    monkeypatch.setattr("sys.argv", [str(path), "--help"])   # would print usage and exit
    runpy.run_path(str(path), run_name="__mp_main__")
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""
