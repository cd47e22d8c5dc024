"""Configs: frozen and hashable, TOML round trip, unknown keys named."""
import dataclasses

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
    ("[engine\n", "not valid TOML"),
])
def test_bad_config_names_problem(tmp_path, text, needle):
    p = tmp_path / "p.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        RunConfig.from_toml(p)
    assert needle in str(e.value) and str(p) in str(e.value)
