"""Every public name of sim_backend has a numpydoc docstring (Parameters / Returns where they apply)."""

import inspect

import pytest

import sim_backend


def _needs_parameters(obj) -> bool:
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return False
    return any(p.name not in ("self", "cls") for p in sig.parameters.values())


def _public_members(cls):
    for name, member in vars(cls).items():
        if name.startswith("_") or not (inspect.isfunction(member) or isinstance(member, (classmethod, staticmethod))):
            continue
        yield name, getattr(cls, name)


@pytest.mark.parametrize("name", sim_backend.__all__)
def test_public_name_has_numpydoc(name):
    obj = getattr(sim_backend, name)
    if not (inspect.isclass(obj) or inspect.isfunction(obj)):
        return  # constants (BOXES, DEFAULT_COHORT, ...) are documented in their modules
    doc = inspect.getdoc(obj)
    assert doc and len(doc.splitlines()[0]) > 10, f"{name} needs a summary line"
    if inspect.isfunction(obj):
        if _needs_parameters(obj):
            assert "Parameters\n----------" in doc, name
        assert "Returns\n-------" in doc, name
    else:
        if _needs_parameters(obj):
            assert "Parameters\n----------" in doc, name
        for mname, member in _public_members(obj):
            mdoc = inspect.getdoc(member)
            assert mdoc, f"{name}.{mname} needs a docstring"
            if _needs_parameters(member):
                assert "Parameters\n----------" in mdoc, f"{name}.{mname}"
            assert "Returns\n-------" in mdoc, f"{name}.{mname}"
