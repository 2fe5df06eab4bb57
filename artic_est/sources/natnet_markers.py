"""Where the model's markers are in a NatNet frame (as the `natnet` package parses it), and the points seen.

Markers. The model definitions (NAT_MODELDEF, asked for on connecting) name the markers of each
marker set (Motive asset) in order. A model marker matches a described marker by its full name, or
by the name without its set's prefix ("Hand:m1" or "Hand_m1" is "m1" in set "Hand"); the legacy
set "all" is used only when it is the only one. Model markers no set describes are NaN (one
warning line on stderr), described markers the model does not use are ignored (one notice line).
In each frame a marker's position comes from its set's marker-set data, or, when the frame has
none for that set (Motive's "Asset Markers" streaming off), from the labelled marker whose id is
asset id << 16 | member (asset id: the rigid body, skeleton or asset description of the same
name, else the set's 1-based order; member: the marker's 1-based place in the set). A marker is
NaN when that labelled marker is flagged occluded (Motive's model-filled positions included: the
filter has its own model), or when its position is 0, 0, 0 (how Motive streams an untracked
member) or not finite. NatNet carries no unit: positions are taken in metres, Motive's default
(leave its streaming "Scale" at 1).

Unlabelled (`unlabelled=True`): each frame yields the points the cameras saw, in no particular
order: every labelled-marker entry not flagged occluded (labelled by an asset or not: its label is
ignored) and the legacy unlabelled ("other") markers not already among them; when a frame has no
labelled-marker list, the marker-set positions instead. Points at 0, 0, 0 or not finite are left out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from .natnet_protocol import OCCLUDED_FLAG

Array = npt.NDArray[np.float64]

PREFIX_SEPARATORS = (":", "_")
"""What may join a marker set's name and a marker's name in Motive's marker names."""


def _strip_prefix(name: str, set_name: str) -> str:
    for separator in PREFIX_SEPARATORS:
        if name.startswith(set_name + separator) and len(name) > len(set_name) + 1:
            return name[len(set_name) + 1 :]
    return name


class MalformedFrame(ValueError):
    """A NatNet frame this source cannot use (internal: NatNetSource counts and skips it)."""


@dataclass(frozen=True)
class MarkerMap:
    """Where each model marker is in a NatNet frame (the rules are in the module doc).

    Attributes:
        labels: The M model marker names, in model order.
        sets: {marker set name: (its size in the description, member indices (k,), model columns (k,))}.
        ids: {labelled-marker id (asset id << 16 | 1-based member): model column}.
        missing: Model markers no marker set describes.
        extra: Described marker names (full) that the model does not use.
    """

    labels: tuple[str, ...]
    sets: dict[str, tuple[int, npt.NDArray[np.intp], npt.NDArray[np.intp]]]
    ids: dict[int, int]
    missing: tuple[str, ...]
    extra: tuple[str, ...]

    @classmethod
    def build(cls, descriptions: Any, labels: Sequence[str], source: str = "natnet") -> MarkerMap:
        """Match `labels` to the marker sets of `descriptions` (a natnet.DataDescriptions).

        Raises:
            MarkerDataError: no marker set is described, or none of its markers is a model marker.
        """
        described = [s for s in descriptions.marker_sets if s.name != "all"] or list(descriptions.marker_sets)
        if not described:
            raise MarkerDataError(
                f"{source}: the server describes no marker set; in Motive, create an asset whose markers are named as the model's "
                f"({list(labels)[:12]}), or stream unlabelled points (`unlabelled`)"
            )
        asset_ids: dict[str, int] = {}
        for group in (descriptions.rigid_bodies, descriptions.skeletons):
            asset_ids.update((d.name, int(d.id_num)) for d in group if d.name is not None)
        asset_ids.update((a.name, int(a.asset_id)) for a in descriptions.assets)
        full: dict[str, tuple[str, int, int]] = {}
        short: dict[str, tuple[str, int, int]] = {}
        for order, marker_set in enumerate(described, start=1):
            asset = asset_ids.get(marker_set.name, order)
            for member, name in enumerate(marker_set.marker_names):
                slot = (marker_set.name, member, (asset << 16) | (member + 1))
                full.setdefault(name, slot)
                short.setdefault(_strip_prefix(name, marker_set.name), slot)
        columns: dict[str, list[tuple[int, int]]] = {}
        ids: dict[int, int] = {}
        used: set[tuple[str, int]] = set()
        missing = []
        for column, label in enumerate(labels):
            found = full[label] if label in full else short.get(label)
            if found is None or found[:2] in used:
                missing.append(label)
                continue
            used.add(found[:2])
            columns.setdefault(found[0], []).append((found[1], column))
            ids[found[2]] = column
        if not used:
            names = [n for s in described for n in s.marker_names]
            raise MarkerDataError(
                f"{source}: no marker label in common with the model; the server has {names[:12]}, "
                f"model expects {list(labels)}; rename the markers in Motive or the model's markers"
            )
        extra = tuple(n for s in described for i, n in enumerate(s.marker_names) if (s.name, i) not in used)
        sets = {}
        for marker_set in described:
            if marker_set.name in columns:
                members, model_columns = zip(*columns[marker_set.name])
                sets[marker_set.name] = (len(marker_set.marker_names), np.array(members, np.intp), np.array(model_columns, np.intp))
        return cls(tuple(labels), sets, ids, tuple(missing), extra)

    def markers(self, frame: Any) -> Array:
        """Positions (M, 3) [m] of the model's markers in a natnet.DataFrame, NaN = missing; MalformedFrame if unusable."""
        out = np.full((len(self.labels), 3), np.nan)
        filled = np.zeros(len(self.labels), dtype=bool)
        for marker_set in frame.marker_sets or ():
            entry = self.sets.get(marker_set.model_name)
            if entry is None:
                continue
            size, members, columns = entry
            if len(marker_set.marker_pos_list) != size:
                n = len(marker_set.marker_pos_list)
                raise MalformedFrame(f"marker set {marker_set.model_name!r} has {n} markers, described {size}")
            if size:
                out[columns] = np.asarray(marker_set.marker_pos_list, dtype=float)[members]
                filled[columns] = True
        for marker in frame.labeled_markers or ():
            column = self.ids.get(marker.id_num)
            if column is None:
                continue
            if marker.param is not None and marker.param & OCCLUDED_FLAG:
                out[column] = np.nan
            elif not filled[column]:
                out[column] = marker.pos
        return _checked(out, keep_rows=True)


def _checked(points: Array, keep_rows: bool) -> Array:
    """NaN (or, without keep_rows, drop) rows at 0, 0, 0 or with a NaN; MalformedFrame on an infinite coordinate."""
    if np.isinf(points).any():
        raise MalformedFrame("infinite coordinate")
    unusable = (points == 0).all(axis=1) | np.isnan(points).any(axis=1)
    if keep_rows:
        points[unusable] = np.nan
        return points
    return points[~unusable]


def frame_points(frame: Any) -> Array:
    """The points (K, 3) [m] seen in a natnet.DataFrame, labels ignored (the rules are in the module doc)."""
    points = [m.pos for m in frame.labeled_markers or () if m.param is None or not m.param & OCCLUDED_FLAG]
    if not frame.labeled_markers:
        points = [p for s in frame.marker_sets or () for p in s.marker_pos_list]
    seen = set(points)
    points += [p for p in frame.unlabeled_marker_pos or () if p not in seen]
    return _checked(np.array(points, dtype=float).reshape(-1, 3), keep_rows=False)
