"""NumPy NPZ marker files: `time` (T,) s, `markers` (T, M, 3) m with NaN = missing, `labels` (M,), optional `rate` Hz."""

from __future__ import annotations

import os
import zipfile

import numpy as np

from ..errors import MarkerDataError
from .base import MarkerData, atomic_output, checked, estimate_rate

_KEYS = ("time", "markers", "labels")


def read_npz(path: str | os.PathLike[str]) -> MarkerData:
    """Read an NPZ marker file (no pickled objects).

    Args:
        path: The .npz file.

    Returns:
        The recording; rate from `rate` in [Hz], else estimated from the times.

    Raises:
        MarkerDataError: not an NPZ archive, a missing key, labels that are not strings, a rate <= 0.
    """
    source = os.fspath(path)
    try:
        archive = np.load(source, allow_pickle=False)
    except (OSError, EOFError, ValueError, zipfile.BadZipFile):
        raise MarkerDataError(f"{source}: not an NPZ archive; save time, markers, labels with np.savez") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise MarkerDataError(f"{source}: a single .npy array, not an NPZ archive; save time, markers, labels with np.savez")
    with archive:
        missing = [key for key in _KEYS if key not in archive.files]
        if missing:
            raise MarkerDataError(f"{source}: no {missing} in the archive (it has {archive.files}); store {list(_KEYS)}")
        try:
            times, markers, labels = (archive[key] for key in _KEYS)
            rate = archive["rate"] if "rate" in archive.files else None
        except ValueError:  # an object array would need pickle: refused
            raise MarkerDataError(f"{source}: holds Python objects; store numbers, and labels as np.array(labels, dtype=str)") from None
        except (OSError, EOFError, zipfile.BadZipFile) as error:
            raise MarkerDataError(f"{source}: damaged NPZ archive ({error}); write it again") from None
    if labels.dtype.kind not in "US" or labels.ndim != 1:
        raise MarkerDataError(f"{source}: labels are {labels.dtype} of shape {labels.shape}, not a 1-D string array")
    names = [label.decode() if isinstance(label, bytes) else str(label) for label in labels.tolist()]
    if rate is None:
        rate_hz = estimate_rate(np.asarray(times, dtype=float), source)
    elif rate.size != 1 or not float(rate) > 0:
        raise MarkerDataError(f"{source}: rate is {rate.tolist()}; store the capture rate in Hz, a positive number")
    else:
        rate_hz = float(rate)
    return checked(source, times, markers, names, rate_hz)


def write_npz(path: str | os.PathLike[str], data: MarkerData) -> None:
    """Write a recording as a compressed NPZ, exact.

    Args:
        path: The .npz file to write; replaced only once it is complete.
        data: The recording.

    Raises:
        MarkerDataError: the data are invalid or the file cannot be written.
    """
    target = os.fspath(path)
    data = checked(target, data.times, data.markers, data.labels, data.rate)
    with atomic_output(target) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, time=data.times, markers=data.markers, labels=np.array(data.labels, dtype=str), rate=data.rate)
