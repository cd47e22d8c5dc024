"""Configs: frozen and hashable, TOML round trip, unknown keys named."""
import dataclasses
import inspect

import pytest

from cropheight_jax.config import RunConfig
from cropheight_jax.errors import ConfigError


def test_configs_hashable_and_frozen():
    cfg = RunConfig()
    for section in (cfg.side_rgb, cfg.depth, cfg.engine):
        hash(section)
        f = dataclasses.fields(section)[0]
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(section, f.name, getattr(section, f.name))


def test_toml_round_trip(tmp_path):
    cfg = RunConfig()
    p = tmp_path / "p.toml"
    p.write_text(cfg.to_toml())
    assert RunConfig.from_toml(p) == cfg


def test_override_changes_field(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text("[engine]\nbatch_size = 3\nhist_bin_m = 0.1\n")
    cfg = RunConfig.from_toml(p)
    assert cfg.engine.batch_size == 3 and cfg.engine.hist_bin_m == 0.1


@pytest.mark.parametrize("text,needle", [
    ("[engine]\nbatch_sise = 3\n", "engine.batch_sise"),
    ("[engin]\nbatch_size = 3\n", "[engin]"),
    ("[engine]\nbatch_size = 'x'\n", "engine.batch_size"),
    ("[engine]\nbatch_size = 0\n", "batch_size"),
    ("[depth]\nrow_min_rise_m = -0.01\n", "row_min_rise_m"),
    ("[engine\n", "not valid TOML"),
])
def test_bad_config_names_problem(tmp_path, text, needle):
    p = tmp_path / "p.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        RunConfig.from_toml(p)
    assert needle in str(e.value) and str(p) in str(e.value)


def _config_classes():
    import cropheight_jax.config as config
    return [RunConfig, *config.SECTIONS.values()]


@pytest.mark.parametrize("cls", _config_classes(), ids=lambda c: c.__name__)
def test_every_field_is_documented_beside_it(cls):
    """Each field carries its contract as an attribute docstring (what, units, allowed
    values); the class docstring stays short."""
    from cropheight_jax.config.base import field_docs
    docs = field_docs(cls)
    missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name, "").strip()]
    assert not missing, f"{cls.__name__}: fields without a doc: {missing}"
    assert len(inspect.cleandoc(cls.__doc__).splitlines()) <= 4, cls.__name__


def test_printed_config_has_every_doc_as_a_comment_and_reads_back(tmp_path):
    from cropheight_jax.config.base import field_docs
    cfg = RunConfig().override({"engine": {"batch_size": 3}, "side_rgb": {
        "hue_band": [30.0, 90.0, 40.0, 255.0, 30.0, 255.0]}})
    text = cfg.to_toml()
    text.encode("ascii")                   # any console encoding can print it
    lines = text.splitlines()
    for section, obj in dataclasses.asdict(cfg).items():
        docs = field_docs(type(getattr(cfg, section)))
        for name in obj:
            i = next(i for i, ln in enumerate(lines)
                     if ln.startswith((f"{name} = ", f"# {name} = ")))
            assert lines[i - 1].startswith("# ") and not lines[i - 1].startswith(f"# {name} ="), \
                (section, name)
            first_word = docs[name].split()[0]
            above = " ".join(ln[2:] for ln in lines[max(0, i - 30):i] if ln.startswith("# "))
            assert first_word in above, (section, name)
    p = tmp_path / "p.toml"
    p.write_text(text)
    assert RunConfig.from_toml(p) == cfg
    # the comments are the only difference from the values-only form
    bare = [ln for ln in lines if ln and not ln.startswith("#")]
    assert bare == [ln for ln in cfg.to_toml(comments=False).splitlines()
                    if ln and not ln.startswith("#")]


# ---- config depends on nothing above it --------------------------------------------------
#: what importing the config must not load: the file layer, the engine, HDF5, JAX
ABOVE_CONFIG = ("h5py", "jax", "cropheight_jax.io", "cropheight_jax.engine",
                "cropheight_jax.pipelines", "cropheight_jax.api")

_LOADED = r"""
import json, sys
{prelude}
import cropheight_jax.config
print("LOADED " + json.dumps(sorted(m for m in sys.modules
      if any(m == a or m.startswith(a + ".") for a in {above!r}))))
"""

#: the config package imported with the package root's ``__init__`` skipped (an empty
#: package object stands in for it), so only what the config modules import is loaded
_BYPASS_ROOT = """
import os, types
root = types.ModuleType("cropheight_jax")
root.__path__ = [os.path.join({repo!r}, "cropheight_jax")]
sys.modules["cropheight_jax"] = root
"""


def _loaded_after_config_import(prelude: str = "", code: str | None = None) -> list[str]:
    import json
    import subprocess
    import sys

    from tests.conftest import REPO
    code = code or _LOADED.format(prelude=prelude.format(repo=REPO), above=ABOVE_CONFIG)
    env = dict(__import__("os").environ, PYTHONPATH=REPO)
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("LOADED ")][-1]
    return json.loads(line[len("LOADED "):])


def test_config_modules_import_nothing_above_config():
    """Fresh interpreter, package root bypassed: the config modules themselves load no
    h5py, JAX, io, engine or pipelines (only the stdlib, ``cropheight_jax.errors`` and
    each other)."""
    assert _loaded_after_config_import(_BYPASS_ROOT) == []


def test_importing_config_loads_nothing_above_it():
    """Fresh interpreter, as a user imports it: ``import cropheight_jax.config`` loads no
    h5py, no ``cropheight_jax.io`` and no ``cropheight_jax.engine`` (the package root is
    lazy, and so is the config)."""
    root_loads = _loaded_after_config_import(code=_LOADED.replace(
        "import cropheight_jax.config", "import cropheight_jax").format(
            prelude="", above=ABOVE_CONFIG))
    assert root_loads == []
    assert _loaded_after_config_import() == []
