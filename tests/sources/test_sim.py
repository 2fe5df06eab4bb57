"""simulate and SimulatedSource (sources/sim.py): shapes, the true parameters, a camera model that injects what it says,
settings refused, and the `simulate` command."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.errors import MarkerDataError
from artic_est.sources import SimulatedSource, Truth, read_markers, read_truth, simulate
from artic_est.sources.sim import OUTLIER_M, SWAP_S

from conftest import CHAIN, INDEX_FINGER, ROOT, assert_close

NOISE_RTOL = 0.05  # measured noise std against the asked one
RATIO_ATOL = 0.01  # measured occlusion ratio against the asked one
SIGMAS = 5.0  # binomial / Poisson tolerance in standard deviations

_MODELS: dict[Path, MarkerModel] = {}


def load(path: Path) -> MarkerModel:
    if path not in _MODELS:
        _MODELS[path] = MarkerModel.from_yaml(path)
    return _MODELS[path]


@pytest.fixture
def model(model_path) -> MarkerModel:
    return load(model_path)


def visible_clean(data, truth) -> np.ndarray:
    """(markers - markers_clean) over visible, unswapped, non-outlier samples, shape (n, 3)."""
    keep = ~truth.occluded & ~truth.swapped & ~truth.outliers
    return (data.markers - truth.markers_clean)[keep]


# shapes and parameters --------------------------------------------------------------------------


def test_shapes_and_names(model):
    data, truth = simulate(model, seconds=1.0, rate=100.0)
    n_frames = 100
    assert data.markers.shape == truth.markers_clean.shape == (n_frames, model.n_markers, 3)
    assert truth.q.shape == (n_frames, model.nq) and truth.qd.shape == truth.qdd.shape == (n_frames, model.nv)
    assert_close(truth.time, np.arange(n_frames) / 100.0, atol=0)
    assert data.labels == truth.labels == model.marker_names
    assert truth.joints == model.joint_names and truth.param_names == model.params.names
    assert data.rate == 100.0


def test_true_params_are_used_and_the_model_is_left_as_it_was():
    model = load(INDEX_FINGER)
    before = model.p.copy()
    p = before.copy()
    p[model.params.index("pip_flex.length")] += 0.005
    p[model.params.index("m7.x")] -= 0.003
    _, truth = simulate(model, seconds=0.5, rate=100.0, noise=0.0, params=p)
    assert_close(model.p, before, atol=0)
    assert_close(truth.params, p, atol=0)
    for k in (0, 20, 49):
        assert_close(truth.markers_clean[k], model.h(p, truth.q[k]), atol=1e-12)
    model.set_params(before)


# cameras ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("noise", [0.003, 0.0005])
def test_noise_std_is_as_asked(model, noise):
    data, truth = simulate(model, seconds=10.0, noise=noise, occlusion=0.2, seed=2)
    residual = visible_clean(data, truth)
    assert abs(residual.std() / noise - 1) < NOISE_RTOL
    assert abs(residual.mean()) < 0.05 * noise


def test_no_noise_gives_clean_markers(model):
    data, truth = simulate(model, seconds=1.0, noise=0.0)
    assert_close(data.markers, truth.markers_clean, atol=0)


@pytest.mark.parametrize("ratio", [0.1, 0.5])
def test_occlusion_ratio_is_as_asked_and_nan_marks_it(model, ratio):
    data, truth = simulate(model, seconds=10.0, occlusion=ratio, seed=4)
    hidden = np.isnan(data.markers)
    assert np.array_equal(hidden.any(axis=2), hidden.all(axis=2))  # a sample is hidden whole
    assert np.array_equal(hidden[:, :, 0], truth.occluded)
    assert abs(hidden[:, :, 0].mean() - ratio) < RATIO_ATOL
    assert truth.occlusion_ratio == pytest.approx(hidden[:, :, 0].mean())


def test_bursts_hide_contiguous_runs_of_one_marker_or_one_link(model):
    rate, burst_s = 200.0, 0.25
    data, truth = simulate(model, seconds=20.0, rate=rate, bursts=1.0, burst_s=burst_s, seed=5)
    assert truth.n_bursts > 5
    expected = np.zeros_like(truth.occluded)
    links = np.array([m.link for m in model.config.markers])
    for (first, end), which in zip(truth.bursts, truth.burst_markers):
        assert end - first == round(burst_s * rate) or end == len(data)  # one run of burst_s
        expected[first:end, which] = True
        chosen = set(links[which])
        assert which.sum() == 1 or (len(chosen) == 1 and np.array_equal(which, links == chosen.pop()))
    assert np.array_equal(truth.occluded, expected)
    assert np.array_equal(np.isnan(data.markers[:, :, 0]), expected)


def test_burst_count_is_poisson():
    model = load(CHAIN)
    rate_per_s, seconds, seeds = 2.0, 20.0, range(10)
    counts = [simulate(model, seconds=seconds, rate=50.0, bursts=rate_per_s, seed=s)[1].n_bursts for s in seeds]
    mean = rate_per_s * seconds * len(seeds)
    assert abs(sum(counts) - mean) < SIGMAS * np.sqrt(mean)


@pytest.mark.parametrize("probability", [0.02, 0.2])
def test_outliers_are_as_many_as_asked_and_thrown_2_to_4_cm(model, probability):
    data, truth = simulate(model, seconds=10.0, noise=0.0, occlusion=0.1, outliers=probability, seed=6)
    visible = int((~truth.occluded).sum())
    expected = probability * visible
    assert abs(truth.n_outliers - expected) < SIGMAS * np.sqrt(expected * (1 - probability))
    assert not (truth.outliers & truth.occluded).any()
    distance = np.linalg.norm(data.markers - truth.markers_clean, axis=2)
    thrown = distance[truth.outliers]
    assert thrown.min() >= OUTLIER_M[0] - 1e-12 and thrown.max() <= OUTLIER_M[1] + 1e-12
    assert_close(distance[~truth.outliers & ~truth.occluded], 0.0, atol=1e-15)


def test_swaps_are_as_many_as_asked_and_exchange_two_labels():
    model = load(INDEX_FINGER)
    rate, per_s, seconds, seeds = 240.0, 2.0, 10.0, range(10)
    total = checked = 0
    for seed in seeds:
        data, truth = simulate(model, seconds=seconds, rate=rate, noise=0.0, swaps=per_s, seed=seed)
        total += truth.n_swaps
        for first, end, a, b in truth.swaps:
            assert a != b
            assert SWAP_S[0] * rate - 1 <= end - first <= SWAP_S[1] * rate + 1 or end == len(data)
        events = [tuple(int(x) for x in row) for row in truth.swaps]
        lone = [e for i, e in enumerate(events) if not any(overlap(e, o) for j, o in enumerate(events) if j != i)]
        checked += len(lone)
        for first, end, a, b in lone:
            assert truth.swapped[first:end, [a, b]].all()
            assert_close(data.markers[first:end, a], truth.markers_clean[first:end, b], atol=0)
            assert_close(data.markers[first:end, b], truth.markers_clean[first:end, a], atol=0)
        exact = ~truth.swapped
        assert_close(data.markers[exact], truth.markers_clean[exact], atol=0)
    mean = per_s * seconds * len(seeds)
    assert abs(total - mean) < SIGMAS * np.sqrt(mean)
    assert checked > 0.5 * total


def overlap(e: tuple[int, ...], o: tuple[int, ...]) -> bool:
    """Whether two swap events share a frame and a marker."""
    return o[0] < e[1] and e[0] < o[1] and bool({o[2], o[3]} & {e[2], e[3]})


def test_everything_at_once_keeps_the_truth_consistent(model):
    data, truth = simulate(model, seconds=5.0, noise=0.002, occlusion=0.1, bursts=1.0, outliers=0.05, swaps=1.0, seed=7)
    assert np.array_equal(np.isnan(data.markers[:, :, 0]), truth.occluded)
    assert not np.isnan(data.markers[~truth.occluded]).any()
    assert truth.n_outliers > 0 and truth.n_swaps > 0 and truth.occlusion_ratio > 0.1


# determinism -----------------------------------------------------------------------------------


def test_same_seed_same_recording_and_motion_independent_of_cameras(model):
    settings = dict(seconds=2.0, rate=100.0, occlusion=0.2, bursts=1.0, outliers=0.05, swaps=1.0)
    a, ta = simulate(model, seed=11, **settings)
    b, tb = simulate(model, seed=11, **settings)
    np.testing.assert_array_equal(a.markers, b.markers)
    np.testing.assert_array_equal(ta.q, tb.q)
    c, tc = simulate(model, seed=12, **settings)
    assert not np.array_equal(ta.q, tc.q)
    _, quiet = simulate(model, seconds=2.0, rate=100.0, noise=0.0, seed=11)
    np.testing.assert_array_equal(ta.q, quiet.q)


# the source ------------------------------------------------------------------------------------


def test_simulated_source_yields_the_frames(model):
    source = SimulatedSource(model, seconds=0.5, rate=100.0, occlusion=0.1)
    frames = list(source)
    assert len(frames) == len(source) == 50
    assert source.rate == 100.0 and source.labels == model.marker_names
    t, frame = frames[10]
    assert t == pytest.approx(0.1) and frame.shape == (model.n_markers, 3)
    np.testing.assert_array_equal(frame, source.data.markers[10])
    assert isinstance(source.truth, Truth)


# errors ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "settings, word",
    [
        ({"seconds": 0}, "seconds"),
        ({"seconds": 0.001}, "frame"),
        ({"seconds": 1e9}, "GiB in memory; give at most"),
        ({"rate": -1}, "rate"),
        ({"rate": float("nan")}, "rate"),
        ({"noise": -0.001}, "noise"),
        ({"occlusion": 1.0}, "occlusion"),
        ({"occlusion": -0.1}, "occlusion"),
        ({"bursts": -1}, "bursts"),
        ({"burst_s": 0}, "burst_s"),
        ({"outliers": 1.5}, "outliers"),
        ({"swaps": float("inf")}, "swaps"),
        ({"speed": 0}, "speed"),
        ({"seed": -3}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"params": np.zeros(3)}, "params"),
    ],
)
def test_bad_settings_are_one_line_errors(settings, word):
    with pytest.raises(MarkerDataError, match=word) as error:
        simulate(load(CHAIN), **settings)
    assert "\n" not in str(error.value)


def test_swaps_on_one_marker_name_the_fix_and_the_command_its_flag(tmp_path, capsys):
    urdf = tmp_path / "one_marker.urdf"
    urdf.write_text("".join(line for line in (ROOT / "tests/models/one_joint.urdf").open() if "marker_r" not in line))
    with pytest.raises(MarkerDataError, match=r"^swaps: the model has 1 marker; a label swap needs two, give `swaps=0`$"):
        simulate(MarkerModel.from_urdf(urdf), seconds=0.1, swaps=1)
    assert main(["simulate", "--urdf", str(urdf), "--swaps", "1", "--out", str(tmp_path / "trial.npz")]) == 2
    error = capsys.readouterr().err.splitlines()[-1]  # after a first run's "compiling" notice
    assert error == "error: --swaps: the model has 1 marker; a label swap needs two, give --swaps 0"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one_marker.urdf"]


# CLI -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("ext", [".npz", ".csv", ".c3d"])
def test_cli_writes_markers_and_truth(tmp_path, capsys, ext):
    out = tmp_path / f"trial{ext}"
    argv = ["simulate", "--config", str(CHAIN), "--seconds", "1", "--rate", "100", "--noise", "0.002",
            "--occlusion", "0.1", "--outliers", "0.01", "--swaps", "1", "--bursts", "1", "--seed", "3", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    summary = capsys.readouterr().out
    assert summary.count("\n") == 1 and "100 frames" in summary and "trial.truth.npz" in summary
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([out.name, "trial.truth.npz"])
    data = read_markers(out, load(CHAIN).marker_names)
    truth = read_truth(tmp_path / "trial.truth.npz")
    assert data.markers.shape == truth.markers_clean.shape
    np.testing.assert_array_equal(np.isnan(data.markers[:, :, 0]), truth.occluded)
    settings = dict(seconds=1, rate=100, noise=0.002, occlusion=0.1, outliers=0.01, swaps=1, bursts=1, seed=3)
    expected, _ = simulate(load(CHAIN), **settings)
    np.testing.assert_allclose(data.markers, expected.markers, atol=1e-6, equal_nan=True)  # C3D stores float32 mm


@pytest.mark.parametrize(
    "flags",
    [
        ["--rate", "0"],
        ["--seconds", "-1"],
        ["--seconds", "1e9"],
        ["--occlusion", "1"],
        ["--noise", "-0.1"],
        ["--outliers", "2"],
        ["--swaps", "-1"],
        ["--burst-s", "0"],
        ["--seed", "-1"],
    ],
)
def test_cli_bad_flags_exit_2_with_one_line_and_no_files(tmp_path, capsys, flags):
    out = tmp_path / "trial.npz"
    code = main(["simulate", "--plugin", "index_finger", *flags, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"error: {flags[0]}: ") and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_cli_unsupported_format_leaves_nothing(tmp_path, capsys):
    assert main(["simulate", "--config", str(CHAIN), "--seconds", "0.2", "--out", str(tmp_path / "x.tsv")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_cli_removes_the_markers_when_the_truth_cannot_be_written(tmp_path, monkeypatch, capsys):
    import artic_est.sources.sim as sim

    def fail(path, truth):
        raise MarkerDataError(f"{path}: cannot write (disk full)")

    monkeypatch.setattr(sim, "write_truth", fail)
    assert main(["simulate", "--config", str(CHAIN), "--seconds", "0.2", "--out", str(tmp_path / "x.npz")]) == 2
    assert "disk full" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
