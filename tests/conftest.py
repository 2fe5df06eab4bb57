"""Shared fixtures and helpers: paths to the repo's models, a NaN-rejecting assert_close, the calibrations several folders share."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads: what the artic-est command runs with (cli/common.py)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
MODELS = Path(__file__).resolve().parent / "models"
INDEX_FINGER = ROOT / "plugins" / "index_finger" / "model.yaml"
INDEX_FINGER_URDF = ROOT / "urdf" / "index_finger.urdf"
CHAIN = MODELS / "chain.yaml"
CHAIN_FLOATING = MODELS / "chain_floating.yaml"
IN_CI = os.environ.get("CI", "").lower() == "true"


def assert_close(actual, expected, atol: float = 1e-9, rtol: float = 0.0) -> None:
    """np.testing.assert_allclose that also fails on any NaN in either array."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    assert not np.isnan(actual).any(), "actual contains NaN"
    assert not np.isnan(expected).any(), "expected contains NaN"
    np.testing.assert_allclose(actual, expected, atol=atol, rtol=rtol)


@pytest.fixture(params=[INDEX_FINGER, CHAIN, CHAIN_FLOATING], ids=["index_finger", "chain", "chain_floating"])
def model_path(request) -> Path:
    """Each repo model config in turn: the reference finger, a fixed chain, a floating chain."""
    return request.param


@pytest.fixture(scope="session")
def opensim():
    """The `opensim` package, its log file off; skipped where it does not install, but never in CI."""
    try:
        import opensim
    except ImportError as error:  # wheels: Linux / Windows, CPython 3.11-3.13 (see the test extra)
        reason = f"opensim does not import here ({error}); pip install 'opensim>=4.6' (Linux, Python 3.11-3.13)"
        if IN_CI:
            pytest.fail(f"CI=true: {reason}")
        pytest.skip(reason)
    opensim.Logger.removeFileSink()  # else an opensim.log in the working folder
    opensim.Logger.setLevelString("warn")
    return opensim


@pytest.fixture(scope="module")
def scenario():
    """`subjects.scenario`: the index finger's subject calibrated from 200 frames, another recording to track, its truth."""
    from subjects import scenario

    return scenario()


@pytest.fixture(scope="module")
def calibrated():
    """`subjects.calibrated_finger`: noisy markers of a perturbed index finger and their calibration."""
    from subjects import calibrated_finger

    return calibrated_finger()



@pytest.fixture(scope="module")
def finger():
    """The index finger plugin's model (a module's own `finger` fixture takes precedence)."""
    from artic_est.body.model import MarkerModel

    return MarkerModel.from_yaml(INDEX_FINGER)


@pytest.fixture(scope="module")
def recording(finger):
    """A 6 s simulated recording of `finger` (480 Hz, 3 mm noise, 10 % occlusion): (data, truth)."""
    from artic_est.sources import simulate

    return simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=3)
