"""The MeshCat scene (viz/scene.py) on a real server, checked through its websocket (what a browser receives, see
meshcat_client.py), and in a real browser."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.viz import (
    COLORS,
    SIGMA_SCALE,
    Scene,
    fingertip_marker,
)

from conftest import IN_CI, INDEX_FINGER, assert_close
from meshcat_client import latest, port_closed, scene_messages

CHROMIUM = "/usr/bin/chromium"


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def visible(transform: np.ndarray) -> bool:
    return bool(np.abs(np.linalg.det(transform[:3, :3])) > 1e-12)


@pytest.mark.meshcat
@pytest.mark.timeout(60)
def test_scene_draws_the_finger_on_a_real_server(finger: MarkerModel) -> None:
    q = finger.neutral()
    q[1:] = [0.5, 0.4, 0.3]
    frame = finger.positions(q) + 0.001
    frame[2] = np.nan  # m3 missing
    gated = np.zeros(finger.n_markers, bool)
    gated[4] = True  # m5 gated
    cov = np.diag([1e-4, 4e-4, 9e-4, 1.6e-3])
    with Scene(finger) as scene:
        scene.show(q, frame, gated, cov)
        objects, transforms = latest(scene_messages(scene.url))
        process = scene.server.process
    assert process.poll() is not None and port_closed(scene.url)  # the server ended with the scene

    root = "/meshcat/artic_est"
    pm = finger.pin_model
    for j in range(pm.njoints):  # one capsule group per joint, placed at the joint's world pose
        base = finger.base_pose().homogeneous
        assert f"{root}/body/{pm.names[j]}/joint" in objects
        assert_close(transforms[f"{root}/body/{pm.names[j]}"], base @ finger.data.oMi[j].homogeneous, atol=1e-12)
    body = objects[f"{root}/body/pip_flex/bone0"]
    assert body["materials"][0]["color"] == COLORS["body"] and body["geometries"][0]["type"] == "CylinderGeometry"

    positions = finger.positions(q)
    for i, name in enumerate(finger.marker_names):
        node = f"{root}/markers/{name}"
        assert_close(transforms[f"{node}/estimated"][:3, 3], positions[i], atol=1e-12)
        assert visible(transforms[f"{node}/estimated/ok"]) == (i != 2)
        assert visible(transforms[f"{node}/estimated/missing"]) == (i == 2)
        assert visible(transforms[f"{node}/measured"]) == (i != 2)
        assert visible(transforms[f"{node}/measured/gated"]) == (i == 4)
        assert visible(transforms[f"{node}/measured/used"]) == (i != 4)
        if i != 2:
            assert_close(transforms[f"{node}/measured"][:3, 3], frame[i], atol=1e-12)
    assert objects[f"{root}/markers/m1/estimated/ok"]["materials"][0]["color"] == COLORS["estimated"]
    assert objects[f"{root}/markers/m5/measured/gated"]["materials"][0]["color"] == COLORS["gated"]

    tip = finger.marker_names[fingertip_marker(finger)]
    assert tip == "m7"
    ellipsoid = transforms[f"{root}/uncertainty/{tip}"]
    _, jac = finger.kinematics(q)
    expected = jac[6] @ cov @ jac[6].T
    shape = ellipsoid[:3, :3]
    assert_close(shape @ shape.T, SIGMA_SCALE**2 * expected, atol=1e-12)
    assert_close(ellipsoid[:3, 3], positions[6], atol=1e-12)


@pytest.mark.meshcat
@pytest.mark.timeout(60)
def test_urdf_visuals_are_drawn_instead_of_capsules(tmp_path: Path) -> None:
    urdf = tmp_path / "boxes.urdf"
    urdf.write_text("""<robot name="boxes">
  <link name="base"><visual><origin xyz="0.05 0 0"/><geometry><box size="0.1 0.02 0.02"/></geometry></visual></link>
  <link name="arm"><visual><origin xyz="0.04 0 0" rpy="0 1.5708 0"/>
    <geometry><cylinder radius="0.01" length="0.08"/></geometry></visual></link>
  <joint name="hinge" type="revolute"><parent link="base"/><child link="arm"/><origin xyz="0.1 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <link name="tip"><visual><geometry><sphere radius="0.01"/></geometry></visual></link>
  <joint name="knuckle" type="revolute"><parent link="arm"/><child link="tip"/><origin xyz="0.08 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <link name="marker_d"/><joint name="jd" type="fixed"><parent link="tip"/><child link="marker_d"/><origin xyz="0.01 0 0.01"/></joint>
  <link name="marker_a"/><joint name="ja" type="fixed"><parent link="base"/><child link="marker_a"/><origin xyz="0.02 0 0.01"/></joint>
  <link name="marker_b"/><joint name="jb" type="fixed"><parent link="arm"/><child link="marker_b"/><origin xyz="0.05 0 0.01"/></joint>
  <link name="marker_c"/><joint name="jc" type="fixed"><parent link="arm"/><child link="marker_c"/><origin xyz="0.07 0.01 0.01"/></joint>
</robot>""")
    model = MarkerModel.from_urdf(urdf)
    with Scene(model) as scene:
        objects, _ = latest(scene_messages(scene.url))
    paths = sorted(objects)
    assert any(p.startswith("/meshcat/artic_est/body/visuals/base") for p in paths)
    assert any(p.startswith("/meshcat/artic_est/body/visuals/arm") for p in paths)
    assert any(p.startswith("/meshcat/artic_est/body/visuals/tip") for p in paths)
    assert not any("/bone" in p for p in paths)


# the real browser -----------------------------------------------------------------------------


def body_pixels(image: np.ndarray) -> int:
    """Pixels of the body's orange-brown, shaded: red well above blue, green in between (not the red x axis)."""
    rgb = image[..., :3].astype(float) * (255.0 if image.dtype.kind == "f" else 1.0)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return int(np.sum((r > 90) & (r - b > 60) & (g > 0.3 * r) & (g < 0.8 * r)))


@pytest.mark.browser
@pytest.mark.meshcat
@pytest.mark.timeout(180)
def test_headless_chromium_shows_the_finger(finger: MarkerModel, tmp_path: Path) -> None:
    browser = CHROMIUM if os.access(CHROMIUM, os.X_OK) else shutil.which("chromium")
    if browser is None:
        if IN_CI:
            pytest.fail("CI=true but Chromium is missing: apt-get install -y --no-install-recommends chromium")
        pytest.skip("Chromium is not installed (apt-get install -y --no-install-recommends chromium)")
    import matplotlib.image

    q = finger.neutral()
    q[1:] = [0.3, 0.5, 0.4]
    shots = {}
    with Scene(finger) as scene:
        scene.show(q, finger.positions(q), None, np.eye(finger.nv) * 1e-4)
        centre = finger.positions(q).mean(axis=0)
        for name, eye in (("finger", centre + np.array([0.0, -0.3, 0.05])), ("away", centre + np.array([0.0, 0.0, -0.3]))):
            target = centre if name == "finger" else centre + np.array([5.0, 5.0, 0.0])  # the finger out of view
            scene.look_at(target, eye if name == "finger" else target + np.array([0.0, -0.3, 0.05]))
            shot = tmp_path / f"{name}.png"
            command = [browser, "--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--disable-gpu",
                       "--disable-background-networking", "--no-first-run", f"--user-data-dir={tmp_path / name}",
                       f"--screenshot={shot}", "--window-size=640,480", "--virtual-time-budget=5000", scene.url]  # fmt: skip
            result = subprocess.run(command, capture_output=True, timeout=120)
            assert result.returncode == 0 and shot.is_file(), result.stderr.decode()[-2000:]
            shots[name] = matplotlib.image.imread(shot)
    assert shots["finger"].shape[:2] == (480, 640)
    assert body_pixels(shots["finger"]) > 500  # the ~15 cm finger at 0.3 m: over a thousand pixels
    assert body_pixels(shots["away"]) < 50  # and they are the finger's: looking away leaves none
