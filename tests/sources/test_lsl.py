"""Live LSL on loopback (the real pylsl / liblsl): LslSource (sources/lsl.py) mapping by the MoCap XML, clocks, counts;
stream_lsl (sources/lsl_sender.py) and LslPublisher (publish/lsl.py) on the wire; tracking, in process and from the CLI.

The only test module that loads pylsl (test_lsl_channels, test_lsl_sender and test_publish_lsl test what needs no
stream): liblsl reads its config once per process, so a second module could not set LSLAPICFG before it.

Discovery stays on this machine: the module fixture points LSLAPICFG at a config of machine scope
before pylsl is first used, and passes it to the sender's process. Every stream has a fresh name,
so tests (and other people's runs on the machine) never see each other's streams.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import itertools
import json
import os
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from xml.etree import ElementTree

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.errors import MarkerDataError
from artic_est.files.angles import angle_columns
from artic_est.publish.lsl import LslPublisher, estimate_channel_names
from artic_est.sources.lsl import LslSource, parse_lsl_url
from artic_est.sources.lsl_sender import stream_lsl
from artic_est.sources.sim import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.recording import Track, filter_recording, filter_source, tracking_errors

from conftest import CHAIN_FLOATING, IN_CI, INDEX_FINGER, ROOT, assert_close
from recordings import mocap_channels

if importlib.util.find_spec("pylsl") is None:  # find_spec does not import it: liblsl must not read its config yet
    if IN_CI:
        pytest.fail("CI=true: pylsl is not installed; pip install -e '.[live]'", pytrace=False)
    pytest.skip("pylsl is not installed; pip install -e '.[live]'", allow_module_level=True)

LSL_API_CFG = """\
[multicast]
ResolveScope = machine
[lab]
KnownPeers = {127.0.0.1}
[log]
level = -2
"""
SETTLE_S = 0.2  # the filter's convergence from its first-frame IK
FLOAT32_M = 1e-7  # a float32 coordinate of a hand-sized scene in mm or m, in [m]


@pytest.fixture(scope="module", autouse=True)
def lsl_env(tmp_path_factory) -> Iterator[dict[str, str]]:
    """LSLAPICFG of machine scope, set before liblsl reads its config; the environment for a sender's process."""
    if "pylsl" in sys.modules and os.environ.get("LSLAPICFG", "") == "":
        pytest.fail("pylsl was imported before tests/sources/test_lsl.py set LSLAPICFG: its discovery would leave this machine")
    path = tmp_path_factory.mktemp("lsl") / "lsl_api.cfg"
    path.write_text(LSL_API_CFG)
    with pytest.MonkeyPatch.context() as patch:
        if "pylsl" not in sys.modules:
            patch.setenv("LSLAPICFG", str(path))
        yield dict(os.environ)


@pytest.fixture(scope="module")
def pylsl(lsl_env):
    import pylsl

    return pylsl


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def fresh_name() -> str:
    return f"artic-test-{uuid.uuid4().hex[:10]}"


def mocap_outlet(
    pylsl, name: str, channels: list[dict[str, str]], fmt=None, rate: float = 0.0, n_channels: int | None = None, kind: str = "MoCap"
):
    """An outlet of len(channels) channels (or n_channels), each described by its dict of XML children."""
    n = len(channels) if n_channels is None else n_channels
    info = pylsl.StreamInfo(name, kind, n, rate, pylsl.cf_float32 if fmt is None else fmt, f"test-{name}")
    if channels:
        parent = info.desc().append_child("channels")
        for fields in channels:
            element = parent.append_child("channel")
            for tag, text in fields.items():
                element.append_child_value(tag, text)
    return pylsl.StreamOutlet(info)


def receive(source: LslSource, n: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """The first n (time, frame) of a source, then close it."""
    with source:
        rows = list(itertools.islice(source, n))
    assert len(rows) == n, source.counts.summary()
    return np.array([t for t, _ in rows]), [frame for _, frame in rows]


# URLs, no stream ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("url", ["lsl://name=Qualisys", "lsl://type=MoCap", "lsl://name=a=b"])
def test_lsl_urls(url: str) -> None:
    key, value = parse_lsl_url(url)
    assert f"lsl://{key}={value}" == url


@pytest.mark.parametrize(
    "url", ["lsl://", "lsl://name=", "lsl://Qualisys", "lsl://host=a", "udp://1.2.3.4:5", "name=Qualisys", "LSL://name=a"]
)
def test_bad_lsl_urls_are_one_line_errors(url: str) -> None:
    with pytest.raises(MarkerDataError, match=r"^url: .*lsl://name=NAME or lsl://type=TYPE") as error:
        parse_lsl_url(url)
    assert "\n" not in str(error.value)


def test_missing_pylsl_is_a_one_line_error(monkeypatch, finger: MarkerModel) -> None:
    monkeypatch.setitem(sys.modules, "pylsl", None)  # import pylsl raises ImportError
    with pytest.raises(MarkerDataError, match=r"^url lsl://name=x: needs the pylsl package; pip install 'artic-est\[live\]'$"):
        LslSource("lsl://name=x", finger.marker_names)
    with pytest.raises(MarkerDataError, match="needs the pylsl package"):
        LslPublisher("lsl://name=x", finger)


# the source ---------------------------------------------------------------------------------------


@pytest.mark.timeout(30)
def test_no_stream_is_an_error_within_the_resolve_timeout(pylsl, finger: MarkerModel) -> None:
    name = fresh_name()
    start = time.monotonic()
    with pytest.raises(
        MarkerDataError,
        match=f"^url lsl://name={name}: no LSL stream with name={name} found in 0.5 s; "
        "check the sender is running, or give a longer `resolve_timeout`$",
    ):
        LslSource(f"lsl://name={name}", finger.marker_names, resolve_timeout=0.5)
    assert time.monotonic() - start < 4.0  # coarse: resolve_byprop would overrun by 5 s (liblsl UnicastMaxRTT)


@pytest.mark.timeout(30)
def test_mocap_xml_in_millimetres_shuffled_with_an_extra_and_an_absent_marker(pylsl, finger: MarkerModel, capsys) -> None:
    """Channels shuffled, an unknown marker 'zz', model marker m7 absent: positions in metres, model order."""
    rng = np.random.default_rng(0)
    stream_markers = [*finger.marker_names[:-1], "zz"]
    channels = mocap_channels(stream_markers, unit="millimeters")
    order = rng.permutation(len(channels))
    name = fresh_name()
    outlet = mocap_outlet(pylsl, name, [channels[i] for i in order], rate=480)
    source = LslSource(f"lsl://name={name}", finger.marker_names, timeout=2.0, resolve_timeout=5)
    assert source.rate == 480 and source.labelled
    sent_m = rng.uniform(-0.1, 0.1, size=(5, len(stream_markers), 3))
    sent_m[2, 1] = np.nan  # m2 hidden in one frame
    sent = (sent_m * 1000).reshape(5, -1)[:, order].astype(np.float32)
    t0 = pylsl.local_clock()
    for k in range(5):
        outlet.push_chunk(sent[k : k + 1], t0 + 0.01 * k)
    times, frames = receive(source, 5)
    stderr = capsys.readouterr().err
    assert "model markers absent from the data, treated as missing: ['m7']" in stderr
    assert "ignoring labels the model does not use: ['zz']" in stderr
    assert_close(times - source.time_correction, t0 + 0.01 * np.arange(5), atol=1e-9)
    expected = np.full((5, finger.n_markers, 3), np.nan)
    expected[:, :-1] = sent_m[:, :-1]
    for k in range(5):
        assert frames[k].shape == (finger.n_markers, 3) and frames[k].dtype == np.float64
        assert np.array_equal(np.isnan(frames[k]), np.isnan(expected[k]))
        visible = ~np.isnan(expected[k][:, 0])
        assert_close(frames[k][visible], expected[k][visible], atol=FLOAT32_M)
    assert source.counts.received == 5 and source.counts.skipped == 0
    assert source.last_receive_s <= time.perf_counter()


@pytest.mark.timeout(30)
def test_label_fallback_in_metres_float64(pylsl, finger: MarkerModel) -> None:
    name = fresh_name()
    channels = mocap_channels(list(reversed(finger.marker_names)), unit=None, marker_tag=False)
    outlet = mocap_outlet(pylsl, name, [{"label": c["label"].lower()} for c in channels], fmt=pylsl.cf_double64)
    source = LslSource(f"lsl://name={name}", finger.marker_names)
    sent = np.random.default_rng(1).normal(size=(finger.n_markers, 3))
    outlet.push_chunk(sent[::-1].reshape(1, -1), pylsl.local_clock())
    _, frames = receive(source, 1)
    assert source.rate == 0.0
    assert_close(frames[0], sent, atol=0)  # float64 metres: exact


@pytest.mark.timeout(30)
def test_a_stream_without_xml_needs_model_order(pylsl, finger: MarkerModel) -> None:
    name = fresh_name()
    m = finger.n_markers
    outlet = mocap_outlet(pylsl, name, [], n_channels=3 * m)
    with pytest.raises(MarkerDataError, match="name no markers .* pass `order=model`") as error:
        LslSource(f"lsl://name={name}", finger.marker_names)
    assert "\n" not in str(error.value)
    with pytest.raises(MarkerDataError, match=f"needs exactly 3 × {m + 1} = {3 * m + 3} channels"):
        LslSource(f"lsl://name={name}", [*finger.marker_names, "extra"], order="model")
    source = LslSource(f"lsl://name={name}", finger.marker_names, order="model")
    sent = np.arange(3 * m, dtype=np.float32).reshape(1, -1) / 100
    outlet.push_chunk(sent, pylsl.local_clock())
    _, frames = receive(source, 1)
    assert_close(frames[0], sent.reshape(m, 3), atol=FLOAT32_M)


@pytest.mark.timeout(60)
def test_the_track_command_names_its_flags_in_the_sources_errors(pylsl, tmp_path, finger: MarkerModel, capsys) -> None:
    """The source names its arguments (url, `order=model`, `resolve_timeout`); track re-words them with its flags."""
    from artic_est.cli import main

    url = f"lsl://name={fresh_name()}"
    outlet = mocap_outlet(pylsl, url.partition("=")[2], [], n_channels=3 * finger.n_markers)  # no XML: no marker names
    track = ["track", "--config", str(INDEX_FINGER), "--out", str(tmp_path / "angles.csv"), "--resolve-timeout", "0.5", "--source"]
    assert main([*track, url]) == 2
    error = capsys.readouterr().err.splitlines()[-1]  # after a first run's "compiling" notice
    assert error.startswith(f"error: --source {url}: the stream's {3 * finger.n_markers} channels name no markers")
    assert error.endswith("or pass --lsl-order model to read x, y, z per marker in the model's order")
    del outlet
    missing = f"lsl://name={fresh_name()}"
    assert main([*track, missing]) == 2
    assert capsys.readouterr().err == (
        f"error: --source {missing}: no LSL stream with name={missing.partition('=')[2]} found in 0.5 s; "
        "check the sender is running, or give a longer --resolve-timeout\n"
    )
    assert list(tmp_path.iterdir()) == []


@pytest.mark.timeout(30)
def test_late_and_malformed_samples_are_counted_and_skipped(pylsl) -> None:
    name = fresh_name()
    outlet = mocap_outlet(pylsl, name, mocap_channels(["a", "b"], unit="m"), fmt=pylsl.cf_double64)
    source = LslSource(f"lsl://name={name}", ["a", "b"], timeout=0.5)
    t0 = pylsl.local_clock()
    frame = np.zeros((1, 6))
    for dt, value in [(0.0, 0.0), (0.02, 0.0), (0.01, 0.0), (0.03, np.inf), (0.04, 0.0), (0.04, 0.0)]:
        frame[0, 4] = value
        outlet.push_chunk(frame, t0 + dt)
    with source:
        times = [t - source.time_correction for t, _ in source]
    assert_close(np.array(times) - t0, [0.0, 0.02, 0.04, 0.04], atol=1e-9)  # equal times are in order
    assert (source.counts.received, source.counts.late, source.counts.malformed) == (4, 1, 1)
    assert source.counts.summary() == "received 4, late 1, malformed 1"


@pytest.mark.timeout(30)
def test_a_confidence_at_or_below_zero_makes_the_marker_missing(pylsl) -> None:
    name = fresh_name()
    channels = [*mocap_channels(["a", "b"], unit="m"), {"label": "b_conf", "marker": "b", "type": "Confidence"}]
    kind = f"Mocap-{name}"  # a type of its own: other runs on this machine stream MoCap too
    outlet = mocap_outlet(pylsl, name, channels, fmt=pylsl.cf_double64, kind=kind)
    source = LslSource(f"lsl://type={kind.upper()}", ["a", "b"])  # a type matches in any case
    t0 = pylsl.local_clock()
    for k, confidence in enumerate([1.0, 0.0, -1.0, np.nan, 0.5]):
        outlet.push_chunk(np.array([[1.0, 2, 3, 4, 5, 6, confidence]]), t0 + 0.01 * k)
    _, frames = receive(source, 5)
    assert [bool(np.isnan(f[1]).all()) for f in frames] == [False, True, True, True, False]
    assert all(np.array_equal(f[0], [1.0, 2, 3]) for f in frames)


@pytest.mark.timeout(30)
def test_a_string_stream_is_refused(pylsl) -> None:
    name = fresh_name()
    outlet = mocap_outlet(pylsl, name, [], fmt=pylsl.cf_string, n_channels=3)
    with pytest.raises(MarkerDataError, match="channels are not numbers"):
        LslSource(f"lsl://name={name}", ["a"])
    del outlet


@pytest.mark.timeout(30)
def test_stop_and_seconds_end_the_stream(pylsl) -> None:
    name = fresh_name()
    outlet = mocap_outlet(pylsl, name, mocap_channels(["a"]))
    stop = threading.Event()
    with LslSource(f"lsl://name={name}", ["a"], timeout=60, stop=stop) as source:
        threading.Timer(0.2, stop.set).start()
        assert list(source) == []
    with LslSource(f"lsl://name={name}", ["a"], timeout=60, seconds=0.2) as source:
        assert list(source) == []
    del outlet


def _stream_in_thread(url: str, data, **options) -> tuple[threading.Thread, dict]:
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(counts=stream_lsl(url, data, **options)))
    thread.start()
    return thread, result


@pytest.mark.timeout(60)
def test_stream_lsl_round_trip_keeps_nan_markers_and_times(pylsl, finger: MarkerModel) -> None:
    data, _ = simulate(finger, seconds=0.5, rate=480, noise=0.001, occlusion=0.2, seed=2)
    url = f"lsl://name={fresh_name()}"
    sender, result = _stream_in_thread(url, data, realtime=False)
    with LslSource(url, finger.marker_names, timeout=0.5) as source:
        rows = list(source)
    sender.join(timeout=10)
    counts = result["counts"]
    assert counts.consumer and counts.sent == counts.frames == len(data) == len(rows) == source.counts.received
    times = np.array([t for t, _ in rows]) - source.time_correction - counts.time_offset
    frames = np.array([frame for _, frame in rows])
    assert_close(times, data.times, atol=1e-9)
    assert np.isnan(data.markers).any()
    assert np.array_equal(np.isnan(frames), np.isnan(data.markers))
    visible = ~np.isnan(data.markers)
    assert_close(frames[visible], data.markers[visible], atol=FLOAT32_M)


@pytest.mark.timeout(60)
def test_unlabelled_yields_the_visible_points_only(pylsl, finger: MarkerModel) -> None:
    data, _ = simulate(finger, seconds=0.2, rate=240, noise=0.001, occlusion=0.3, seed=3)
    url = f"lsl://name={fresh_name()}"
    sender, _ = _stream_in_thread(url, data, realtime=False, unit="m")
    with LslSource(url, ["ignored"], timeout=0.5, unlabelled=True) as source:
        assert not source.labelled
        rows = list(source)
    sender.join(timeout=10)
    assert len(rows) == len(data)
    for (_, points), frame in zip(rows, data.markers):
        visible = frame[~np.isnan(frame[:, 0])]
        assert points.shape == visible.shape
        if len(visible):
            assert_close(points, visible, atol=FLOAT32_M)


@pytest.mark.timeout(90)
def test_in_process_tracking_over_lsl(pylsl, finger: MarkerModel) -> None:
    """outlet -> LslSource -> JerkEKF -> LslPublisher: every frame arrives; the track is the offline one, close to
    the truth; each estimate is published at its frame's time."""
    data, truth = simulate(finger, seconds=1.5, rate=480, noise=0.001, occlusion=0.05, seed=4)
    url, published = f"lsl://name={fresh_name()}", fresh_name()
    sender, result = _stream_in_thread(url, data, realtime=False)
    with (
        LslSource(url, finger.marker_names, timeout=0.5) as source,
        LslPublisher(f"lsl://name={published}", finger, source.rate) as publisher,
    ):
        inlet = pylsl.StreamInlet(pylsl.resolve_byprop("name", published, 1, 5.0)[0], max_buflen=60)
        inlet.open_stream(5.0)
        track, _ = filter_source(finger, source, on_estimate=lambda estimate, _: publisher.send(estimate))
        values, stamps = inlet.pull_chunk(timeout=2.0, max_samples=len(data) + 1, min_samples=len(data))
    sender.join(timeout=10)
    assert result["counts"].sent == source.counts.received == len(track) == len(data) == publisher.sent == len(stamps)
    assert_close(stamps, track.time, atol=0)
    assert_close(np.array(values)[:, 0], track.q[:, 0], atol=0)  # mcp_abd, a revolute joint: q itself
    track = dataclasses.replace(track, time=track.time - source.time_correction - result["counts"].time_offset)
    offline, _ = filter_recording(finger, data)
    assert_close(track.time, offline.time, atol=1e-9)
    assert_close(track.q, offline.q, atol=1e-5)  # float32 mm on the wire: the same filter run
    settled = track.time > SETTLE_S
    errors = tracking_errors(finger, track, truth.time, truth.q)[settled]
    coverage = np.mean(np.abs(errors) <= 2 * track.q_std[settled], axis=0)
    assert np.all(coverage > 0.8), coverage
    assert np.all(np.sqrt(np.mean(errors**2, axis=0)) < np.radians(3.0))  # 0.3-1.8 deg at 1 mm noise


SENDER = """
import json, sys
from artic_est.body.model import MarkerModel
from artic_est.sources.lsl_sender import stream_lsl
from artic_est.sources.sim import simulate
model = MarkerModel.from_yaml(sys.argv[1])
data, _ = simulate(model, seconds=0.5, rate=480, noise=0.001, occlusion=0.1, seed=5)
counts = stream_lsl(sys.argv[2], data, realtime=True, wait_s=30)
print(json.dumps({"sent": counts.sent, "consumer": counts.consumer, "time_offset": counts.time_offset}))
"""


@pytest.mark.timeout(90)
def test_across_processes(lsl_env, pylsl, finger: MarkerModel) -> None:
    """A sender in another process (its own liblsl, the same LSLAPICFG): every frame, the sender's clock."""
    url = f"lsl://name={fresh_name()}"
    sender = subprocess.Popen(
        [sys.executable, "-c", SENDER, str(INDEX_FINGER), url],
        cwd=ROOT,
        env=lsl_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        with LslSource(url, finger.marker_names, timeout=1.0, resolve_timeout=60) as source:
            rows = list(source)
        stdout, stderr = sender.communicate(timeout=30)
    finally:
        if sender.poll() is None:
            sender.kill()
            sender.communicate()
    assert sender.returncode == 0, stderr
    sent = json.loads(stdout.splitlines()[-1])
    data, _ = simulate(finger, seconds=0.5, rate=480, noise=0.001, occlusion=0.1, seed=5)
    assert sent["consumer"] and sent["sent"] == len(data) == len(rows) == source.counts.received
    times = np.array([t for t, _ in rows]) - source.time_correction - sent["time_offset"]
    assert_close(times, data.times, atol=1e-9)
    frames = np.array([frame for _, frame in rows])
    assert np.array_equal(np.isnan(frames), np.isnan(data.markers))
    assert_close(frames[~np.isnan(frames)], data.markers[~np.isnan(data.markers)], atol=FLOAT32_M)


# the publisher ------------------------------------------------------------------------------------


def _one_row_track(estimate) -> Track:
    return Track.from_estimates([estimate])


@pytest.mark.timeout(30)
@pytest.mark.parametrize("path", [INDEX_FINGER, CHAIN_FLOATING], ids=["index_finger", "chain_floating"])
def test_publisher_sends_the_angle_csv_columns_at_the_frame_time(pylsl, path) -> None:
    model = MarkerModel.from_yaml(path)
    q = model.random_configuration(np.random.default_rng(6), margin=0.2)
    ekf = JerkEKF(model)
    estimate = ekf.step(12.375, model.positions(q))
    name = fresh_name()
    with LslPublisher(f"lsl://name={name}", model, rate=480) as publisher:
        found = pylsl.resolve_byprop("name", name, 1, 5.0)
        inlet = pylsl.StreamInlet(found[0])
        info = inlet.info(5.0)
        inlet.open_stream(5.0)
        publisher.send(estimate)
        values, stamp = inlet.pull_sample(timeout=5.0)
        assert publisher.sent == 1
    columns = angle_columns(model, _one_row_track(estimate))
    del columns["time"]
    root = ElementTree.fromstring(info.as_xml())
    channels = root.findall("./desc/channels/channel")
    assert [c.findtext("label") for c in channels] == list(columns) == list(publisher.names) == estimate_channel_names(model)
    units = dict(zip(columns, (c.findtext("unit") for c in channels)))
    assert units["nis"] == units["markers_used"] == "none"
    assert {units[name] for name in model.joint_names} <= {"rad", "m"}
    assert (info.channel_format(), info.nominal_srate(), info.type()) == (pylsl.cf_double64, 480.0, "JointAngles")
    assert stamp == 12.375  # the frame's time, no clock correction asked
    assert_close(values, [float(v[0]) for v in columns.values()], atol=0)
    if model.floating:
        assert units["base_x"] == "m" and units["base_rx_std"] == "rad"


@pytest.mark.timeout(60)
def test_track_command_from_an_lsl_stream_publishes_its_estimates_to_lsl(pylsl, tmp_path, finger: MarkerModel, capsys) -> None:
    """`artic-est track --source lsl://name=IN --publish lsl://name=OUT`: every frame tracked, the estimates on OUT
    at the frames' LSL times, equal to the rows of the angle CSV."""
    from artic_est.cli import main
    from artic_est.sources.lsl import _resolve

    data, _ = simulate(finger, seconds=3.0, rate=240, noise=0.002, seed=11)
    name_in, name_out = fresh_name(), fresh_name()
    received: list[tuple[float, list[float]]] = []

    def listen() -> None:
        found = _resolve(pylsl, "name", name_out, 20.0, threading.Event())  # resolve_byprop may overrun by 5 s
        inlet = pylsl.StreamInlet(found[0])
        inlet.open_stream(5.0)
        while True:
            values, stamp = inlet.pull_sample(timeout=2.0)
            if values is None:
                return
            received.append((stamp, values))

    sender = threading.Thread(target=stream_lsl, args=(f"lsl://name={name_in}", data), kwargs={"wait_s": 10.0})
    listener = threading.Thread(target=listen)
    sender.start()
    listener.start()
    out = tmp_path / "angles.npz"
    code = main(["track", "--config", str(INDEX_FINGER), "--source", f"lsl://name={name_in}", "--publish", f"lsl://name={name_out}",
                 "--idle-timeout", "1.5", "--out", str(out)])  # fmt: skip
    sender.join(10)
    listener.join(10)
    assert code == 0
    lines = capsys.readouterr().out
    assert f"lsl: received {len(data)}, late 0, malformed 0; published {len(data)} estimates" in lines
    with np.load(out) as table:
        times, joints = table["time"], np.column_stack([table[j] for j in finger.joint_names])
    assert len(times) == len(data)
    assert len(received) > len(data) // 5  # the listener joins while the first estimates go out (resolving takes ~1 s here)
    for stamp, values in received:
        k = int(np.argmin(np.abs(times - stamp)))
        assert abs(times[k] - stamp) < 1e-6
        channel = estimate_channel_names(finger)
        assert_close([values[channel.index(j)] for j in finger.joint_names], joints[k], atol=1e-12)
