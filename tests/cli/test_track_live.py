"""`artic-est track --source` from a simulated QTM and Motive, unlabelled points, and the live flags refused up front.

LSL's command-line test is in sources/test_lsl.py, whose fixture keeps liblsl's discovery on this machine.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.sources.natnet_server import NatNetServer
from artic_est.sources.qtm_server import QtmServer
from artic_est.sources.sim import simulate
from artic_est.tracking.recording import Track, filter_recording, tracking_errors

from conftest import INDEX_FINGER

SETTLE_S = 0.2


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def tracked(path, model: MarkerModel) -> Track:
    """The angles NPZ `track` wrote, as a Track (time and q) for tracking_errors."""
    with np.load(path) as table:
        q = np.column_stack([table[name] for name in model.joint_names])  # the finger: nq = nv, one column per joint
        n = len(q)
        zeros = np.zeros((n, model.nv))
        return Track(table["time"], q, zeros, zeros, zeros, np.zeros(n), np.zeros(n, np.int64), np.zeros((n, 0), bool),
                     np.zeros((n, 0), bool), np.zeros((n, model.nv, model.nv)))  # fmt: skip


def rmse(model: MarkerModel, track: Track, truth) -> np.ndarray:
    errors = tracking_errors(model, track, truth.time, truth.q)[track.time > SETTLE_S]
    return np.sqrt(np.mean(errors**2, axis=0))


@pytest.mark.timeout(60)
def test_track_from_a_simulated_qtm(tmp_path, finger: MarkerModel, capsys) -> None:
    data, truth = simulate(finger, seconds=1.0, rate=240, noise=0.002, occlusion=0.1, seed=21)
    out = tmp_path / "angles.npz"
    with QtmServer(data, realtime=False) as server:
        assert main(["track", "--config", str(INDEX_FINGER), "--source", server.url, "--idle-timeout", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"qtm: received {len(data)}, lost 0" in printed
    offline, _ = filter_recording(finger, data)
    assert np.all(rmse(finger, tracked(out, finger), truth) <= 1.05 * rmse(finger, offline, truth) + 1e-9)


@pytest.mark.timeout(60)
def test_track_unlabelled_points_from_a_simulated_motive(tmp_path, finger: MarkerModel, capsys) -> None:
    """Motive sends only unlabelled points, shuffled: `--unlabelled` labels them by the filter."""
    data, truth = simulate(finger, seconds=1.0, rate=240, noise=0.002, occlusion=0.1, seed=22)
    out = tmp_path / "angles.npz"
    with NatNetServer(data, realtime=False, labelled=False) as server:
        code = main(["track", "--config", str(INDEX_FINGER), "--source", server.url, "--unlabelled", "--idle-timeout", "1",
                     "--out", str(out)])  # fmt: skip
    assert code == 0
    printed = capsys.readouterr().out
    assert f"natnet: received {len(data)}" in printed and "searches" in printed
    offline, _ = filter_recording(finger, data)
    assert np.all(rmse(finger, tracked(out, finger), truth) <= 1.1 * rmse(finger, offline, truth))


@pytest.mark.timeout(60)
def test_points_without_labels_tracked_as_labelled_name_the_unlabelled_flag(tmp_path, finger: MarkerModel, capsys) -> None:
    data, _ = simulate(finger, seconds=0.5, rate=240, seed=23)
    with NatNetServer(data, realtime=False, labelled=False) as server:
        url = server.url
        assert main(["track", "--config", str(INDEX_FINGER), "--source", url, "--out", str(tmp_path / "a.csv")]) == 2
    error = capsys.readouterr().err.splitlines()[-1]
    assert error.startswith(f"error: --source {url}: the server describes no marker set") and error.endswith("(--unlabelled)")


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--source", "tcp://127.0.0.1:5000"], "--source: 'tcp://127.0.0.1:5000' is not a live address"),
        (["--source", "udp://127.0.0.1:0", "--publish", "qtm://127.0.0.1"], "--publish: 'qtm://127.0.0.1' is not a live address"),
        (["--source", "qtm://127.0.0.1:1"], "--source qtm://127.0.0.1:1: no QTM answered"),
        (["--source", "lsl://nam=x"], "--source: 'lsl://nam=x' is not an LSL stream; write lsl://name=NAME or lsl://type=TYPE"),
        (["--source", "natnet://127.0.0.1:1:2"], "--source: 'natnet://127.0.0.1:1:2' is not a NatNet address"),
        (["--source", "udp://127.0.0.1:0", "--publish", "udp://127.0.0.1:99999"], "--publish: 'udp://127.0.0.1:99999' is not a UDP"),
        (["--source", "udp://127.0.0.1:0", "--resolve-timeout", "0"], "--resolve-timeout: 0.0 is not a duration > 0"),
        (["--publish", "udp://127.0.0.1:9"], "--publish and --seconds need --source URL"),
    ],
)
def test_bad_live_flags_are_one_line_errors(tmp_path, capsys, argv: list[str], says: str) -> None:
    out = tmp_path / "angles.csv"
    assert main(["track", "--config", str(INDEX_FINGER), *argv, "--idle-timeout", "0.5", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not out.exists()


@pytest.mark.parametrize(("module", "url"), [("qtm_rt", "qtm://127.0.0.1"), ("natnet", "natnet://127.0.0.1")])
def test_a_missing_vendor_package_names_the_extra(tmp_path, capsys, monkeypatch, module: str, url: str) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # import raises ImportError
    assert main(["track", "--config", str(INDEX_FINGER), "--source", url, "--out", str(tmp_path / "a.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'artic-est[live]'" in err[0], err
