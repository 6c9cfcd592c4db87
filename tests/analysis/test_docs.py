"""The public API is documented (numpydoc sections) and its examples run."""

from __future__ import annotations

import doctest
import importlib
import inspect

import pytest

import app.analysis as analysis

MODULES = [
    "anova",
    "apa",
    "confirmation",
    "interval_bias",
    "nonparametric",
    "perceived_weight",
    "posthoc",
    "psychometric",
    "tables",
    "tracks",
]


# The public functions and classes (the constants of __all__ have no docstring of their own).
DOCUMENTED = [
    n for n in analysis.__all__ if inspect.isfunction(getattr(analysis, n)) or inspect.isclass(getattr(analysis, n))
]


@pytest.mark.parametrize("name", DOCUMENTED)
def test_public_names_have_numpydoc_docstrings(name):
    obj = getattr(analysis, name)
    doc = inspect.getdoc(obj)
    assert doc, f"{name} has no docstring"
    if inspect.isfunction(obj):
        params = [p for p in inspect.signature(obj).parameters if p not in ("self",)]
        if params:
            assert "Parameters\n----------" in doc, f"{name}: no Parameters section"
        assert "Returns\n-------" in doc, f"{name}: no Returns section"


def test_first_docstring_line_kept():
    assert analysis.__doc__.splitlines()[0] == (
        "Pure statistics for AssistLab studies (numpy/scipy only; no web, no database)."
    )


@pytest.mark.parametrize("module", MODULES)
def test_doctests(module):
    mod = importlib.import_module(f"app.analysis.{module}")
    result = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0


def test_no_pandas_or_web_imports_at_runtime():
    import subprocess
    import sys

    code = (
        "import sys, app.analysis; "
        "bad = [m for m in ('pandas', 'statsmodels', 'pingouin', 'fastapi', 'sqlalchemy') "
        "if m in sys.modules]; print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
