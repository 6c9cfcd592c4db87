"""The rig path's public names have numpydoc docstrings, by the rule of test_docstrings.py."""

import inspect

import pytest

from sim_backend import (
    lsl,
    realtime_loop,
    rig,
    rig_calibration,
    rig_emulator,
    rig_factory,
    simulated_rig,
    trial_runner,
    udp_rig,
    wire,
)

MODULES = (
    rig,
    rig_factory,
    realtime_loop,
    trial_runner,
    simulated_rig,
    udp_rig,
    wire,
    rig_emulator,
    lsl,
    rig_calibration,
)
NAMES = [
    (m, n) for m in MODULES for n in m.__all__ if inspect.isclass(getattr(m, n)) or inspect.isfunction(getattr(m, n))
]


def _needs_parameters(obj) -> bool:
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return False
    return any(p.name not in ("self", "cls") for p in sig.parameters.values())


def _check(label, obj, doc):
    assert doc and len(doc.splitlines()[0]) > 10, f"{label} needs a summary line"
    if _needs_parameters(obj):
        assert "Parameters\n----------" in doc, f"{label}: Parameters"


@pytest.mark.parametrize("module, name", NAMES, ids=[f"{m.__name__}.{n}" for m, n in NAMES])
def test_public_name_has_numpydoc(module, name):
    obj = getattr(module, name)
    if inspect.isclass(obj) and issubclass(obj, Exception):
        assert inspect.getdoc(obj)
        return
    _check(name, obj, inspect.getdoc(obj))
    if inspect.isfunction(obj):
        assert "Returns\n-------" in inspect.getdoc(obj), f"{name}: Returns"
        return
    for mname, member in vars(obj).items():
        if mname.startswith("_") or not (inspect.isfunction(member) or isinstance(member, (classmethod, staticmethod))):
            continue
        member = getattr(obj, mname)
        mdoc = inspect.getdoc(member)
        _check(f"{name}.{mname}", member, mdoc)
        assert "Returns\n-------" in mdoc, f"{name}.{mname}: Returns"
