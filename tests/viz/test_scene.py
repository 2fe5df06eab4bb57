"""MeshCat: a real server, the scene checked through its websocket (what a browser receives), a real browser.

The websocket client is tornado's (MeshCat's server runs on tornado): on connecting, the server sends
the whole scene tree as msgpack messages, then every later command.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import socket
import subprocess
from pathlib import Path

import numpy as np
import pytest
import umsgpack

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.errors import ArticError
from artic_est.sources.sim import simulate
from artic_est.tracking.recording import filter_recording
from artic_est.viz import (
    COLORS,
    DISPLAY_HZ,
    SIGMA_SCALE,
    LiveView,
    MeshcatServer,
    Scene,
    ellipsoid_transform,
    fingertip_marker,
    probe_server,
    sweep_configurations,
)

from conftest import CHAIN, IN_CI, INDEX_FINGER, assert_close

CHROMIUM = "/usr/bin/chromium"


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def scene_messages(web_url: str, idle_s: float = 1.0) -> list[dict]:
    """Every message a browser connecting to the server now receives, until idle_s passes without one."""
    import tornado.websocket

    async def collect() -> list[dict]:
        connection = await tornado.websocket.websocket_connect(web_url.replace("http://", "ws://").replace("/static/", "/"))
        messages = []
        try:
            while True:
                message = await asyncio.wait_for(connection.read_message(), idle_s)
                if message is None:
                    break
                messages.append(umsgpack.unpackb(message))
        except asyncio.TimeoutError:  # noqa: UP041 - not yet the builtin TimeoutError on Python 3.10 (requires-python >= 3.10)
            pass
        finally:
            connection.close()
        return messages

    return asyncio.run(collect())


def latest(messages: list[dict]) -> tuple[dict[str, dict], dict[str, np.ndarray]]:
    """The objects and the latest transform (4, 4) by path."""
    objects, transforms = {}, {}
    for message in messages:
        if message["type"] == "set_object":
            objects[message["path"]] = message["object"]
        elif message["type"] == "set_transform":
            transforms[message["path"]] = np.array(message["matrix"]).reshape(4, 4).T  # column-major
    return objects, transforms


def port_closed(url: str) -> bool:
    host, port = url.split("//")[1].split("/")[0].split(":")
    with socket.socket() as sock:
        sock.settimeout(1.0)
        return sock.connect_ex((host, int(port))) != 0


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
@pytest.mark.timeout(90)
def test_live_view_draws_from_its_own_process_while_the_filter_runs(finger: MarkerModel) -> None:
    data, _ = simulate(finger, seconds=2.0, occlusion=0.1, seed=1)
    with MeshcatServer() as server:
        view = LiveView(finger, server=server)
        track, _ = filter_recording(finger, data, on_estimate=view.publish)
        view.close()  # shows the last estimate, then stops the display process
        assert not view._process.is_alive() and server.process.poll() is None  # the server is the caller's
        objects, transforms = latest(scene_messages(server.web_url))
        assert view.frames_drawn >= 1
    assert port_closed(server.web_url)
    assert "/meshcat/artic_est/uncertainty/m7" in objects
    last = finger.positions(track.q[-1])  # the final estimate is what the scene shows
    assert_close(transforms["/meshcat/artic_est/markers/m7/estimated"][:3, 3], last[6], atol=1e-12)
    with LiveView(finger) as own:  # a view that started its server ends it
        url = own.url
    assert port_closed(url) and not own._process.is_alive()


@pytest.mark.meshcat
@pytest.mark.timeout(60)
def test_joining_a_running_server_leaves_it_running(finger: MarkerModel) -> None:
    with MeshcatServer() as server:
        assert probe_server(server.zmq_url) == server.web_url
        with Scene(finger, zmq_url=server.zmq_url) as scene:
            assert scene.url == server.web_url
        assert server.process.poll() is None  # the scene did not own it
        assert "/meshcat/artic_est/markers/m1/estimated" in latest(scene_messages(server.web_url))[1]
    assert server.process is None or server.process.poll() is not None


def test_probing_a_dead_address_is_a_one_line_error() -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]  # nobody listens there once closed
    with pytest.raises(ArticError, match="no MeshCat server answers"):
        probe_server(f"tcp://127.0.0.1:{port}", timeout_s=0.3)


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


def test_ellipsoid_semi_axes_are_two_sigma() -> None:
    cov = np.diag([1e-6, 4e-6, 9e-6])
    transform = ellipsoid_transform(np.array([1.0, 2.0, 3.0]), cov)
    assert_close(sorted(np.linalg.norm(transform[:3, :3], axis=0)), [2e-3, 4e-3, 6e-3], atol=1e-12)
    assert np.linalg.det(transform[:3, :3]) > 0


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
