"""The kernels' decorator (kernels/jit.py): every compiled kernel cached on disk, releasing the GIL, exact arithmetic."""

from __future__ import annotations

import importlib
import pkgutil

import numba
from numba.core.caching import NullCache

import artic_est.kernels
from artic_est.kernels import jit
from artic_est.kernels.update import gated_update

KERNEL_MODULES = [m.name for m in pkgutil.iter_modules(artic_est.kernels.__path__) if m.name != "jit"]


def kernels() -> dict[str, numba.core.registry.CPUDispatcher]:
    """Every numba dispatcher defined in a kernel module, by qualified name."""
    found = {}
    for name in KERNEL_MODULES:
        module = importlib.import_module(f"artic_est.kernels.{name}")
        for attr, value in vars(module).items():
            if isinstance(value, numba.core.registry.CPUDispatcher) and value.py_func.__module__ == module.__name__:
                found[f"{name}.{attr}"] = value
    return found


def test_every_kernel_is_cached_nogil_and_without_fastmath() -> None:
    found = kernels()
    assert {"prediction.predict_state", "update.gated_update", "smoother.rts_step", "kinematics.marker_kinematics"} <= set(found)
    assert set(KERNEL_MODULES) == {name.split(".")[0] for name in found}  # each module holds at least one kernel
    for name, kernel in found.items():
        assert kernel.targetoptions.get("nogil") is True, name
        assert not kernel.targetoptions.get("fastmath"), name  # the filter's arithmetic is IEEE, reproducible
        assert not isinstance(kernel._cache, NullCache), f"{name}: compiled without cache=True"


def test_compiled_says_whether_the_cache_is_on_disk(tmp_path, monkeypatch) -> None:
    """What the CLI's "compiling the filter's kernels" notice hangs on: numba's index file of gated_update."""
    monkeypatch.setattr(gated_update._cache._cache_file, "_index_path", str(tmp_path / "absent.nbi"))
    assert jit.compiled() is False
    (tmp_path / "absent.nbi").write_bytes(b"")
    assert jit.compiled() is True
