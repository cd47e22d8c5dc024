"""The pipelines' error rule (``cropheight_jax.pipelines`` docstring): every invalid input
raises a ValueError; calibration from a session's attributes raises CalibrationError,
which the CLI also reports as a one-line CropHeightError."""
import ast
import builtins
import glob
import os

import pytest

import cropheight_jax.errors as errors
from cropheight_jax.pipelines import depth as P

PIPELINES = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "cropheight_jax", "pipelines")


def _raised_names(path):
    """(exception class name, innermost function it is raised in) of every ``raise X(...)``."""
    with open(path) as fh:
        tree = ast.parse(fh.read())
    out = []

    def visit(node, where):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                visit(child, child.name)
                continue
            if isinstance(child, ast.Raise) and isinstance(child.exc, ast.Call) \
                    and isinstance(child.exc.func, ast.Name):
                out.append((child.exc.func.id, where))
            visit(child, where)
    visit(tree, "<module>")
    return out


def test_pipelines_raise_only_value_errors():
    bad = []
    for path in sorted(glob.glob(os.path.join(PIPELINES, "*.py"))):
        for name, where in _raised_names(path):
            if where == "__getattr__" and name == "AttributeError":   # module attribute protocol
                continue
            cls = getattr(errors, name, None) or getattr(builtins, name, None)
            if not (isinstance(cls, type) and issubclass(cls, ValueError)):
                bad.append(f"{os.path.basename(path)}:{where} raises {name}")
    assert not bad, bad


def test_calibration_error_is_both():
    assert issubclass(errors.CalibrationError, ValueError)
    assert issubclass(errors.CalibrationError, errors.CropHeightError)
    attrs = dict(fx=385.2, fy=384.6, cx=321.3, cy=237.7, depth_scale_m=0.001,
                 camera_pitch_deg=45.0, mast_height_m=3.2)
    with pytest.raises(ValueError, match="must be finite") as e:
        P.DepthCalib.from_attrs(dict(attrs, fx=float("nan")), source="field.h5")
    assert isinstance(e.value, errors.CropHeightError) and str(e.value).startswith("field.h5: ")
    assert e.value.exit_code == 2
