"""Public names loaded on first use (lazy.py): a name's submodule is imported when the name is first asked for."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import artic_est.sources.base
from artic_est.lazy import lazy_names

from conftest import ROOT


def test_a_name_is_imported_from_its_submodule_and_kept() -> None:
    namespace: dict = {"__all__": ["MarkerData", "read_markers"]}
    getattr_, dir_ = lazy_names("artic_est.sources", {"MarkerData": "base", "read_markers": "files"}, namespace)
    assert getattr_("MarkerData") is artic_est.sources.base.MarkerData
    assert namespace["MarkerData"] is artic_est.sources.base.MarkerData  # kept: the next use is a plain look-up
    assert dir_() == ["MarkerData", "__all__", "read_markers"]  # loaded or not, every public name is listed


def test_an_unknown_name_is_an_attribute_error() -> None:
    getattr_, _ = lazy_names("artic_est.sources", {"MarkerData": "base"}, {})
    with pytest.raises(AttributeError, match="^module 'artic_est.sources' has no attribute 'simulate'$"):
        getattr_("simulate")  # a real name, but not in this table
    with pytest.raises(AttributeError):
        artic_est.sources.no_such_name  # noqa: B018 - a package using lazy_names


def test_names_load_on_first_use_and_not_before() -> None:
    """In a fresh interpreter: importing a package loads none of its submodules; a name loads its own only."""
    code = (
        "import json, sys\n"
        "import artic_est.sources as s\n"
        "before = sorted(m for m in sys.modules if m.startswith('artic_est.sources.'))\n"
        "s.check_scale\n"
        "after = sorted(m for m in sys.modules if m.startswith('artic_est.sources.'))\n"
        "print(json.dumps([before, after, 'check_scale' in vars(s)]))"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    before, after, kept = json.loads(result.stdout)
    assert before == [] and "artic_est.sources.files" in after and "artic_est.sources.sim" not in after
    assert kept


def test_a_subpackage_loads_as_an_attribute() -> None:
    """`import artic_est as ae; ae.tracking.ParameterEKF` (the README's spelling) in a fresh interpreter; other names stay errors."""
    code = (
        "import artic_est as ae\n"
        "print(ae.tracking.ParameterEKF.__module__)\n"
        "try:\n    ae.no_such_module\nexcept AttributeError:\n    print('refused')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["artic_est.tracking.parameter_ekf", "refused"]
