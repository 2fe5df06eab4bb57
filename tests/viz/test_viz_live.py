"""LiveView (viz/live.py): drawing from its own process while the filter runs, the server its own or the caller's."""

from __future__ import annotations

import pytest

from artic_est.body.model import MarkerModel
from artic_est.sources.sim import simulate
from artic_est.tracking.recording import filter_recording
from artic_est.viz import LiveView, MeshcatServer

from conftest import INDEX_FINGER, assert_close
from meshcat_client import latest, port_closed, scene_messages


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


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
