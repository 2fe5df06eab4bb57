"""Results written to files: angles (CSV, NPZ, OpenSim .mot/.sto), the calibrated YAML, results C3D, gap-filled markers, the .osim model.

Marker files in (C3D, TRC, TSV, CSV, NPZ) are `sources/`. Modules:

    angles.py          angles CSV / NPZ (and the dispatch by extension), the calibrated YAML
    opensim.py         OpenSim's .mot and .sto tables
    marker_results.py  the model's markers from a track: results C3D, gap-filled markers and their std
    osim_export.py     the model as an OpenSim model (artic-est export --osim)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_names

if TYPE_CHECKING:
    from .angles import write_angles, write_calibrated_yaml
    from .marker_results import fill_markers, write_filled, write_results_c3d
    from .opensim import write_mot, write_sto
    from .osim_export import write_osim

_LAZY = {  # public name -> the submodule that defines it
    "write_angles": "angles",
    "write_calibrated_yaml": "angles",
    "fill_markers": "marker_results",
    "write_filled": "marker_results",
    "write_results_c3d": "marker_results",
    "write_mot": "opensim",
    "write_sto": "opensim",
    "write_osim": "osim_export",
}

__all__ = [
    "fill_markers",
    "write_angles",
    "write_calibrated_yaml",
    "write_filled",
    "write_mot",
    "write_osim",
    "write_results_c3d",
    "write_sto",
]


__getattr__, __dir__ = lazy_names(__name__, _LAZY, globals())
