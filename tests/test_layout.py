"""The package's layout rules that a grep can check."""
import pathlib
import re

PKG = pathlib.Path(__file__).parents[1] / "cropheight_jax"
IMPORTS_ARGPARSE = re.compile(r"^\s*(import\s+argparse\b|from\s+argparse\s+import\b)", re.M)


def test_argparse_only_in_the_cli():
    """Every argument parser lives in ``cropheight_jax/cli/``; library modules take keywords."""
    offenders = sorted(str(p.relative_to(PKG.parent)) for p in PKG.rglob("*.py")
                       if PKG / "cli" not in p.parents
                       and IMPORTS_ARGPARSE.search(p.read_text(encoding="utf-8")))
    assert offenders == []


def test_the_check_sees_the_cli():
    """The pattern does match the CLI's own imports (the test above is not vacuous)."""
    cli = [p for p in (PKG / "cli").rglob("*.py")
           if IMPORTS_ARGPARSE.search(p.read_text(encoding="utf-8"))]
    assert cli


#: scripts whose parser stays beside them: stress.py drives the test suite's own
#: harness (tests/reliability), which the installed package cannot import
SCRIPTS_WITH_OWN_PARSER = {"stress.py"}


def test_scripts_are_thin_wrappers_over_the_cli():
    scripts = sorted((PKG.parent / "scripts").glob("*.py"))
    assert scripts
    for p in scripts:
        if p.name in SCRIPTS_WITH_OWN_PARSER:
            continue
        text = p.read_text(encoding="utf-8")
        assert not IMPORTS_ARGPARSE.search(text), p.name
        assert "from cropheight_jax.cli" in text, p.name
