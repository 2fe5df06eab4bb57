"""The simulated QTM (sources/qtm_server.py, qtm_session.py) speaks the RT protocol to qtm-rt's own client: the
parameters, the frames, the errors; serve_qtm serves one client to the end."""

from __future__ import annotations

import asyncio
import threading
import xml.etree.ElementTree as ElementTree

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.errors import MarkerDataError
from artic_est.sources.qtm import QtmSource
from artic_est.sources.qtm_server import QtmServer, serve_qtm
from artic_est.sources.sim import simulate

from conftest import INDEX_FINGER, assert_close
from recordings import assert_equal_with_nan

qtm_rt = pytest.importorskip("qtm_rt")  # the live extra


@pytest.fixture(scope="module")
def recording():
    """Half a second of the finger at 480 Hz, 10 % of the markers hidden: (MarkerData, Truth)."""
    return simulate(MarkerModel.from_yaml(INDEX_FINGER), seconds=0.5, rate=480, noise=0.002, occlusion=0.1, seed=5)


def test_qtm_rt_client_reads_the_parameters_and_the_frames(recording) -> None:
    data, _ = recording

    async def session(port: int):
        events: list = []
        played_out = asyncio.Event()

        def on_event(event) -> None:  # await_event() would miss an event that came before it was called
            events.append(event)
            played_out.set()

        connection = await qtm_rt.connect("127.0.0.1", port, on_event=on_event, timeout=5)
        assert connection is not None
        xml = await connection.get_parameters(["3d"])
        general = await connection.get_parameters(["general"])
        packets: list = []
        await connection.stream_frames(frames="allframes", components=["3d", "3dnolabels"], on_packet=packets.append)
        await asyncio.wait_for(played_out.wait(), 10)
        (event,) = events
        state = await connection.get_state()
        await connection.stream_frames_stop()
        connection.disconnect()
        return xml, general, packets, event, state

    with QtmServer(data, realtime=False) as server:
        xml, general, packets, event, state = asyncio.run(session(server.port))
    root = ElementTree.fromstring(xml)
    assert root.tag == "QTM_Parameters_Ver_1.25"
    assert tuple(label.findtext("Name") for label in root.iterfind("The_3D/Label")) == data.labels
    assert root.findtext("The_3D/Labels") == str(len(data.labels))
    assert ElementTree.fromstring(general).findtext("General/Frequency") == "480"
    assert event == state == qtm_rt.QRTEvent.EventRTfromFileStopped
    assert [p.framenumber for p in packets] == list(range(1, len(data) + 1))
    assert [p.timestamp for p in packets] == [round(t * 1e6) for t in data.times]
    for k in (0, 7, len(data) - 1):
        header, markers = packets[k].get_3d_markers()
        assert header.marker_count == len(data.labels)
        mm = (data.markers[k] * 1000).astype(np.float32).astype(np.float64)
        assert_equal_with_nan(np.array([tuple(m) for m in markers]), mm)
        header, points = packets[k].get_3d_markers_no_label()
        seen = np.flatnonzero(~np.isnan(mm[:, 0]))
        assert header.marker_count == len(seen) == len(points)
        assert [p.id for p in points] == list(seen + 1)
        assert_close(np.array([(p.x, p.y, p.z) for p in points]), mm[seen], atol=0)


def test_qtm_rt_client_gets_the_protocol_errors(recording) -> None:
    data, _ = recording

    async def session(port: int):
        refused = await qtm_rt.connect("127.0.0.1", port, version="1.99", timeout=5)
        connection = await qtm_rt.connect("127.0.0.1", port, version="1.18", timeout=5)
        xml = await connection.get_parameters(["all"])
        frame = await connection.get_current_frame(components=["3dres"])
        with pytest.raises(qtm_rt.QRTCommandException, match="not supported"):
            await connection.stream_frames(components=["6d"])
        with pytest.raises(qtm_rt.QRTCommandException, match="not supported"):
            await connection.take_control("password")
        connection.disconnect()
        return refused, xml, frame

    with QtmServer(data, realtime=False) as server:
        refused, xml, frame = asyncio.run(session(server.port))
    assert refused is None  # qtm-rt's answer to an error reply to "Version"
    root = ElementTree.fromstring(xml)
    assert root.tag == "QTM_Parameters_Ver_1.18" and root.find("General") is not None and root.find("The_3D") is not None
    header, markers = frame.get_3d_markers_residual()
    assert frame.framenumber == 1 and header.marker_count == len(data.labels)
    seen = ~np.isnan(data.markers[0, :, 0])
    assert np.array_equal(np.isnan([m.residual for m in markers]), ~seen)


def test_serve_qtm_serves_one_client_to_the_end(recording) -> None:
    data, _ = recording
    urls: list[str] = []
    listening = threading.Event()
    result: dict = {}

    def serve() -> None:
        result["stream"] = serve_qtm("qtm://127.0.0.1:0", data, realtime=False,
                                     on_listening=lambda url: (urls.append(url), listening.set()))  # fmt: skip

    server = threading.Thread(target=serve)
    server.start()
    assert listening.wait(10)
    with QtmSource(urls[0], data.labels, timeout=5) as source:
        received = sum(1 for _ in source)
    server.join(timeout=10)
    assert not server.is_alive()
    assert received == len(data) and result["stream"].ended and result["stream"].sent == len(data)


def test_a_bad_loss_or_a_taken_port_names_the_argument_and_for_simulate_its_flag(recording, capsys) -> None:
    data, _ = recording
    with pytest.raises(MarkerDataError, match=r"^loss: 1\.5 is not a probability in \[0, 1\]$"):
        QtmServer(data, loss=1.5)
    with QtmServer(data) as taken:
        with pytest.raises(MarkerDataError, match=rf"^url {taken.url}: cannot listen \(.+\); pick another port, or close the program"):
            QtmServer(data, port=taken.port).start()
        assert main(["simulate", "--config", str(INDEX_FINGER), "--seconds", "0.1", "--stream", taken.url]) == 2
    assert capsys.readouterr().err.splitlines()[-1].startswith(f"error: --stream {taken.url}: cannot listen (")
