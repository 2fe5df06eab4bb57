"""Sweeps and replays (viz/playback.py): the sweep inside the limits, `preview` and `track --viz --replay` ending their server."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.viz import DISPLAY_HZ, sweep_configurations

from conftest import CHAIN, INDEX_FINGER, assert_close
from meshcat_client import port_closed


@pytest.mark.meshcat
@pytest.mark.timeout(60)
def test_preview_command_sweeps_and_kills_its_server(capsys) -> None:
    assert main(["preview", "--config", str(INDEX_FINGER), "--sweep-s", "0.1"]) == 0
    out = capsys.readouterr().out
    url = next(line.split()[1] for line in out.splitlines() if line.startswith("MeshCat: "))
    assert "joints: mcp_abd, mcp_flex, pip_flex, dip_flex" in out and "markers: m1, m2" in out
    poses = len(list(sweep_configurations(MarkerModel.from_yaml(INDEX_FINGER), 0.1)))
    assert poses >= 4 * round(0.1 * DISPLAY_HZ) and f"swept 4 joints in {poses + 1} frames" in out
    assert port_closed(url)


@pytest.mark.meshcat
@pytest.mark.timeout(120)
def test_track_viz_and_replay_from_the_command_line(tmp_path: Path, capsys) -> None:
    markers = tmp_path / "trial.npz"
    assert main(["simulate", "--config", str(INDEX_FINGER), "--seconds", "0.5", "--out", str(markers)]) == 0
    code = main(["track", "--config", str(INDEX_FINGER), "--markers", str(markers), "--out", str(tmp_path / "a.csv"),
                 "--viz", "--replay"])  # fmt: skip
    assert code == 0
    out = capsys.readouterr().out
    live, replay = (
        [line.split()[-1] for line in out.splitlines() if line.startswith(f"MeshCat ({kind}): ")] for kind in ("live", "replay")
    )
    assert len(live) == 1 and live == replay  # one server for both
    assert "replayed 0.50 s in" in out
    assert port_closed(live[0])


def test_sweep_stays_inside_the_limits_and_reaches_them() -> None:
    model = MarkerModel.from_yaml(CHAIN)
    poses = list(sweep_configurations(model, seconds_per_joint=0.5))
    assert {name for name, _ in poses} == set(model.joint_names)
    q = np.array([q for _, q in poses])
    bounded = np.isfinite(model.lower)
    assert np.all(q[:, bounded] >= model.lower[bounded] - 1e-12) and np.all(q[:, bounded] <= model.upper[bounded] + 1e-12)
    for name in model.joint_names:
        joint = model.pin_model.joints[model.pin_model.getJointId(name)]
        i = joint.idx_q
        if joint.nq == 1 and np.isfinite(model.lower[i]):
            moving = q[[n == name for n, _ in poses], i]
            assert_close([moving.min(), moving.max()], [model.lower[i], model.upper[i]], atol=1e-12)
