"""The trials of a batch (`artic-est batch`): the files a glob matches, or the rows of a manifest.

A manifest is a CSV with a header line, or a YAML list of mappings (or a mapping whose `trials:`
is that list), one trial each, with the fields

    trial         the trial's name, the stem of its output files (default: the markers file's stem)
    markers       its marker file (required)
    config        its model: a config YAML (a calibrated one too) or a URDF (default: the batch's --config)
    calibrate_on  a recording to calibrate this trial's model on before tracking (implies calibration)

Paths are relative to the manifest's folder; a blank cell or an absent field takes the default;
CSV lines starting with '#' are comments. For example

    trial,markers,config,calibrate_on
    s01_reach,s01/reach.c3d,,s01/static.c3d
    s01_grasp,s01/grasp.c3d,,s01/static.c3d
    s02_reach,s02/reach.c3d,s02/model.yaml,

or in YAML

    trials:
      - {trial: s01_reach, markers: s01/reach.c3d, calibrate_on: s01/static.c3d}
      - {markers: s02/reach.c3d, config: s02/model.yaml}

Every field is checked before any work: one line naming the file, the row (a CSV's line, the
header being row 1; a YAML list's entry, from 1) and the field — an unknown field (with the
closest valid one), a blank `markers`, a file that does not exist, a model that does not load,
a name two rows share or that is not a file name.
"""

from __future__ import annotations

import csv
import difflib
import glob
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import yaml

from ..errors import ArticError, ConfigError

FIELDS = ("trial", "markers", "config", "calibrate_on")


@dataclass(frozen=True)
class Trial:
    """One recording to track.

    Attributes:
        name: The stem of its output files.
        markers: Its marker file (absolute path).
        model: Config YAML or URDF of the body (absolute path).
        calibrate_on: A recording (absolute path) to calibrate on first; None: as the batch says.
    """

    name: str
    markers: str
    model: str
    calibrate_on: str | None = None


def load_model(path: str):
    """The MarkerModel of a config YAML (a calibrated one too) or, for a .urdf, of its marker_<name> links."""
    from ..body.model import MarkerModel

    try:
        return MarkerModel.from_urdf(path) if path.lower().endswith(".urdf") else MarkerModel.from_yaml(path)
    except UnicodeDecodeError:  # a binary file given as a config
        raise ConfigError(f"{path}: not a text file; give a config YAML or a URDF") from None


def glob_trials(patterns: Sequence[str], model: str) -> list[Trial]:
    """A trial per file matching any of `patterns` (`**` spans folders), sorted by path, named by the file's stem.

    Raises:
        ArticError: no file matches.
    """
    files = sorted({os.path.abspath(f) for p in patterns for f in glob.glob(os.path.expanduser(p), recursive=True) if os.path.isfile(f)})
    if not files:
        raise ArticError(f"patterns: no file matches {' '.join(patterns)}; give globs of marker files")
    return [Trial(_stem(f), f, os.path.abspath(model)) for f in files]


def _stem(path: str) -> str:
    return os.path.splitext(os.path.basename(path))[0]


def _bad_name(name: str) -> bool:
    return not name or name.startswith(".") or re.search(r"[/\\\x00]", name) is not None


def _check_fields(where: str, keys) -> None:
    unknown = [str(k) for k in keys if k not in FIELDS]
    if unknown:
        close = difflib.get_close_matches(unknown[0], FIELDS, 1)
        hint = f"did you mean '{close[0]}'?" if close else f"valid: {', '.join(FIELDS)}"
        raise ArticError(f"{where}, '{unknown[0]}': unknown field; {hint}")


def check_names(trials: Sequence[Trial], reserved: Sequence[str] = ()) -> None:
    """ArticError unless every trial has its own file name, none of them `reserved` (the batch's own outputs)."""
    seen: dict[str, Trial] = {}
    for trial in trials:
        if _bad_name(trial.name):
            raise ArticError(f"trial '{trial.name}' ({trial.markers}): not a file name; give one without '/', not starting with '.'")
        if trial.name in reserved:
            raise ArticError(f"trial '{trial.name}' ({trial.markers}): its outputs would overwrite the batch's own; rename it")
        if trial.name in seen:
            raise ArticError(f"trial '{trial.name}': both {seen[trial.name].markers} and {trial.markers}; give them their own names")
        seen[trial.name] = trial


def read_manifest(path: str | os.PathLike, model: str | None = None) -> list[Trial]:
    """The trials a CSV or YAML manifest lists (module docstring), every field checked and every model loaded once.

    Args:
        path: The manifest, .csv or .yaml / .yml.
        model: The default model (config YAML or URDF) of a row without `config`.

    Raises:
        ArticError: one line naming the file, the row and the field.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    trials: list[Trial] = []
    rows: dict[str, int] = {}
    loaded: set[str] = set()
    for row, entry in _entries(path):
        where = f"{path}, row {row}"
        _check_fields(where, entry)
        value = {k: "" if entry.get(k) is None else str(entry[k]).strip() for k in FIELDS}
        files: dict[str, str | None] = {}
        for key in ("markers", "config", "calibrate_on"):
            full = os.path.abspath(os.path.join(folder, os.path.expanduser(value[key]))) if value[key] else None
            if full is not None and not os.path.isfile(full):
                raise ArticError(f"{where}, {key}: no such file {full}")
            files[key] = full
        markers, body = files["markers"], files["config"] or (os.path.abspath(model) if model else None)
        if markers is None:
            raise ArticError(f"{where}, markers: blank; give the trial's marker file")
        if body is None:
            raise ArticError(f"{where}, config: blank and no `model` given; give the row a config or the batch a `model`")
        if body not in loaded:
            try:
                load_model(body)
            except ArticError as error:
                raise ArticError(f"{where}, config: {error}") from None
            loaded.add(body)
        name = value["trial"] or _stem(markers)
        if name in rows:
            raise ArticError(f"{where}, trial: '{name}' is also row {rows[name]}'s; give each trial its own name")
        if _bad_name(name):
            raise ArticError(f"{where}, trial: '{name}' is not a file name; give one without '/', not starting with '.'")
        rows[name] = row
        trials.append(Trial(name, markers, body, files["calibrate_on"]))
    if not trials:
        raise ArticError(f"{path}: lists no trial; give a header line ({','.join(FIELDS)}) and one row per trial")
    return trials


def _entries(path: str) -> list[tuple[int, dict[Any, Any]]]:
    """(row, mapping) per trial of a CSV or YAML manifest."""
    if not os.path.isfile(path):
        raise ArticError(f"{path}: no such manifest file; give the path of a .csv or .yaml manifest")
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".csv", ".yaml", ".yml"):
        raise ArticError(f"{path}: unknown manifest type '{ext}'; give a .csv or a .yaml")
    with open(path, encoding="utf-8-sig", newline="") as handle:
        if ext != ".csv":
            try:
                data = yaml.safe_load(handle)
            except yaml.YAMLError as error:
                raise ArticError(f"{path}: not valid YAML ({' '.join(str(error).split())})") from None
            data = data.get("trials") if isinstance(data, dict) else data
            if not isinstance(data, list) or not all(isinstance(e, dict) for e in data):
                raise ArticError(f"{path}: give a list of trials, each a mapping such as {{trial: t1, markers: t1.c3d}}")
            return list(enumerate(data, start=1))
        lines = [(n, line) for n, line in enumerate(handle, start=1) if line.strip() and not line.lstrip().startswith("#")]
    table = [(n, [cell.strip() for cell in cells]) for (n, _), cells in zip(lines, csv.reader(line for _, line in lines))]
    if not table or "markers" not in table[0][1]:
        found = table[0][1] if table else []
        raise ArticError(f"{path}, row {table[0][0] if table else 1}: the header {found} has no 'markers' column; "
                         f"give a first line {','.join(FIELDS)}")
    (header_row, header), body = table[0], table[1:]
    _check_fields(f"{path}, row {header_row}", header)
    for n, cells in body:
        if len(cells) > len(header):
            raise ArticError(f"{path}, row {n}: {len(cells)} cells for the header's {len(header)} columns; quote a cell holding a comma")
    return [(n, dict(zip(header, cells))) for n, cells in body]
