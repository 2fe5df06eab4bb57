"""Live tracking: latency from a frame's arrival to its estimate published, per source, and the filter's
step time with the MeshCat display (--viz) on vs off.

Latency (UDP): a sender process streams simulated frames in real time (default 480 Hz) to a UdpSource
on loopback; for each frame the JerkEKF steps and a UdpPublisher sends the estimate; the time from the
receive to the send is recorded (the first second, with the first-frame IK, is warm-up). Goals: median
<= 0.3 ms, p99 <= 1 ms.

Latency per source (--sources udp,lsl,qtm,natnet): the same for each live source, its sender or
simulated device in another process (UDP datagrams, an LSL outlet, a simulated QTM, a simulated
Motive): arrival (the source's `last_receive_s`: recvfrom returned, the LSL sample pulled, the QTM or
NatNet packet parsed by the vendor's client) to the estimate's datagram sent; and, where the sender
stamps frames with the machine's monotonic clock (UDP, LSL, QTM), sent to published, the wire and the
vendor client included. LSL discovery is kept on this machine (an lsl_api.cfg of machine scope).

Step time: the filter over a recording as fast as it goes, with no callback (--viz off) and with
LiveView.publish as the callback (--viz on: a display process drawing at 60 Hz on a real MeshCat
server), paced in real time with the mode alternating every second (median and p99 per step), and as
fast as it goes (mean per frame, fastest of the repeats). Goal: on <= 1.1 x off.

    python benchmarks/bench_live.py [--seconds 10] [--rate 480] [--sources udp,lsl,qtm,natnet] [--save out.json]
    python benchmarks/bench_live.py --compare a.json b.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from artic_est.body.model import MarkerModel, plugin_config_path  # noqa: E402
from artic_est.publish.udp import UdpPublisher  # noqa: E402
from artic_est.sources.sim import simulate  # noqa: E402
from artic_est.sources.udp import UdpSource  # noqa: E402
from artic_est.sources.udp_sender import stream_markers  # noqa: E402
from artic_est.tracking.ekf import JerkEKF  # noqa: E402
from artic_est.tracking.recording import filter_recording, filter_source  # noqa: E402

from timing import save_json  # noqa: E402

WARM_UP_S = 1.0


def _sender(url: str, config: str, seconds: float, rate: float, ready, start_after_s: float) -> None:
    model = MarkerModel.from_yaml(config)
    data, _ = simulate(model, seconds=seconds, rate=rate, occlusion=0.1, seed=0)
    ready.set()
    time.sleep(start_after_s)
    stream_markers(url, data)


def percentiles_us(samples_s: np.ndarray) -> dict[str, float]:
    """median, p95, p99, max in [µs] of samples in [s]."""
    us = 1e6 * np.asarray(samples_s)
    return {"median": float(np.median(us)), "p95": float(np.percentile(us, 95)), "p99": float(np.percentile(us, 99)),
            "max": float(us.max()), "n": int(len(us))}  # fmt: skip


def live_latency(model: MarkerModel, config: str, seconds: float, rate: float, view=None) -> dict:
    """Latency recvfrom -> estimate sent, with a sender process at `rate` Hz for `seconds` s."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the estimates' receiver (never read)
    sink.bind(("127.0.0.1", 0))
    source = UdpSource("udp://127.0.0.1:0", model.marker_names, timeout=2.0, seconds=seconds + 30)
    publisher = UdpPublisher(f"udp://127.0.0.1:{sink.getsockname()[1]}", model.nq, model.nv)
    latencies, times = [], []
    clock = time.perf_counter

    def on_estimate(estimate, frame) -> None:
        publisher.send(estimate)
        if view is not None:
            view.publish(estimate, frame)
        latencies.append(clock() - source.last_receive_s)
        times.append(estimate.time)

    context = mp.get_context("spawn")
    ready = context.Event()
    sender = context.Process(target=_sender, args=(source.url, config, seconds, rate, ready, 0.5))
    sender.start()
    if not ready.wait(120):
        raise RuntimeError("the sender process did not start")
    try:
        filter_source(model, source, on_estimate)
    finally:
        sender.join(timeout=30)
        source.close(), publisher.close(), sink.close()
    keep = np.asarray(times) >= WARM_UP_S
    result = percentiles_us(np.asarray(latencies)[keep])
    counts = source.counts
    result.update(received=counts.received, lost=counts.lost, late=counts.late)
    return result


def _device(kind: str, config: str, seconds: float, rate: float, urls, go) -> None:
    """The sender of one source kind, in its own process: frames stamped with time.monotonic() where the protocol allows."""
    from artic_est.sources.udp import encode_frame, parse_udp_url

    model = MarkerModel.from_yaml(config)
    data, _ = simulate(model, seconds=seconds, rate=rate, occlusion=0.1, seed=0)
    if kind == "udp":
        target = parse_udp_url(urls.get(timeout=60))
        go.wait(60)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            start = time.monotonic()
            for k, frame in enumerate(data.markers):
                delay = start + data.times[k] - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                sock.sendto(encode_frame(k, time.monotonic(), frame), target)
    elif kind == "lsl":
        from artic_est.sources.lsl_sender import stream_lsl

        urls.put("lsl://name=artic-est-bench")
        stream_lsl("lsl://name=artic-est-bench", data, wait_s=30.0)  # stamped with the sender's local_clock (monotonic)
    elif kind == "qtm":
        from artic_est.sources.qtm_server import QtmServer

        with QtmServer(data, clock=time.monotonic) as server:
            urls.put(server.url)
            server.ended.wait(seconds + 60)
            time.sleep(0.5)
    else:
        from artic_est.sources.natnet_server import NatNetServer

        with NatNetServer(data) as server:  # NatNet stamps the recording's time: arrival only
            urls.put(server.url)
            server.wait(seconds + 60)


def source_latency(kind: str, model: MarkerModel, config: str, seconds: float, rate: float) -> dict:
    """Arrival -> estimate sent (and sent -> estimate sent where stamped) for one live source kind."""
    from artic_est.sources.live import open_source

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    publisher = UdpPublisher(f"udp://127.0.0.1:{sink.getsockname()[1]}", model.nq, model.nv)
    context = mp.get_context("spawn")
    urls, go = context.Queue(), context.Event()
    device = context.Process(target=_device, args=(kind, config, seconds, rate, urls, go))
    device.start()
    arrival, sent_to_published, times = [], [], []
    clock = time.perf_counter
    stamped = kind in ("udp", "lsl", "qtm")
    ekf = JerkEKF(model)
    ekf.warm_up()
    try:
        if kind == "udp":
            source = open_source("udp://127.0.0.1:0", model.marker_names, timeout=5.0, seconds=seconds + 60)
            urls.put(source.url)
            go.set()
        else:
            source = open_source(urls.get(timeout=120), model.marker_names, timeout=5.0, seconds=seconds + 60, resolve_timeout=60.0)

        def on_estimate(estimate, frame) -> None:
            publisher.send(estimate)
            now = clock()
            arrival.append(now - source.last_receive_s)
            sent_to_published.append(now - estimate.time)  # perf_counter and the senders' monotonic clocks: CLOCK_MONOTONIC
            times.append(now)

        with source:
            filter_source(model, source, on_estimate, ekf)
        counts = source.counts.summary()
    finally:
        device.join(timeout=60)
        publisher.close(), sink.close()
    keep = np.asarray(times) >= (times[0] if times else 0.0) + WARM_UP_S
    if not keep.any():
        raise RuntimeError(f"{kind}: no estimate after the {WARM_UP_S:g} s warm-up ({counts})")
    result = {"arrival_us": percentiles_us(np.asarray(arrival)[keep]), "counts": counts}
    if stamped:
        result["sent_us"] = percentiles_us(np.asarray(sent_to_published)[keep])
    return result


def step_time(model: MarkerModel, seconds: float, rate: float, repeats: int, view) -> dict:
    """Filter step time [µs] (step + the display's publish when on), --viz off vs on.

    Paced: frames at `rate` Hz in real time, the mode alternating every second (so both see the
    same machine), each step timed; median and p99 per mode. Batch: the recording as fast as it
    goes, mean per frame, the fastest of `repeats` runs alternating (the least disturbed by the machine).
    """
    data, _ = simulate(model, seconds=seconds, rate=rate, occlusion=0.1, seed=1)
    filter_recording(model, data)  # warm-up
    clock = time.perf_counter
    ekf = JerkEKF(model)
    timings: dict[bool, list[float]] = {False: [], True: []}
    start = clock()
    for t, frame in data:
        delay = start + t - clock()
        if delay > 0:
            time.sleep(delay)
        on = int(t) % 2 == 1
        t0 = clock()
        estimate = ekf.step(t, frame)
        if on:
            view.publish(estimate, frame, estimate.q_cov)
        if t >= WARM_UP_S:
            timings[on].append(clock() - t0)
    paced = {mode: percentiles_us(np.array(timings[flag])) for mode, flag in (("off", False), ("on", True))}
    off, on = [], []
    for _ in range(repeats):
        off.append(filter_recording(model, data)[0].us_per_frame)
        on.append(filter_recording(model, data, on_estimate=view.publish)[0].us_per_frame)
    return {
        "paced_off_us": paced["off"], "paced_on_us": paced["on"],
        "paced_ratio": paced["on"]["median"] / paced["off"]["median"],
        "batch_off_us": float(np.min(off)), "batch_on_us": float(np.min(on)),
        "batch_ratio": float(np.min(on) / np.min(off)), "frames_drawn": view.frames_drawn,
        "batch_runs_off_us": off, "batch_runs_on_us": on,
    }  # fmt: skip


def run(args: argparse.Namespace) -> dict:
    from artic_est.viz import LiveView

    config = str(plugin_config_path(args.plugin)) if args.config is None else args.config
    model = MarkerModel.from_yaml(config)
    results = {"model": model.config.name, "rate_hz": args.rate, "seconds": args.seconds}
    results["latency_us"] = live_latency(model, config, args.seconds, args.rate)
    if args.sources:
        results["sources"] = {kind: source_latency(kind, model, config, args.seconds, args.rate) for kind in args.sources.split(",")}
    if not args.no_viz:
        with LiveView(model) as view:
            results["latency_viz_us"] = live_latency(model, config, args.seconds, args.rate, view)
            results["step"] = step_time(model, args.seconds, args.rate, args.repeats, view)
    return results


def report(results: dict) -> None:
    print(f"{results['model']}, {results['rate_hz']:g} Hz, {results['seconds']:g} s")
    for key, label in (("latency_us", "recvfrom -> estimate sent"), ("latency_viz_us", "same, --viz on")):
        if key in results:
            r = results[key]
            print(f"{label:<28} median {r['median']:7.1f} µs  p95 {r['p95']:7.1f}  p99 {r['p99']:7.1f}  max {r['max']:8.1f}"
                  f"  ({r['n']} frames; lost {r['lost']}, late {r['late']})")
    for kind, r in results.get("sources", {}).items():
        a = r["arrival_us"]
        line = f"{kind + ': arrival -> published':<28} median {a['median']:7.1f} µs  p99 {a['p99']:7.1f}"
        if "sent_us" in r:
            line += f"   sent -> published median {r['sent_us']['median']:7.1f} µs  p99 {r['sent_us']['p99']:7.1f}"
        print(f"{line}  ({r['counts']})")
    if "step" in results:
        s = results["step"]
        off, on = s["paced_off_us"], s["paced_on_us"]
        print(f"{'filter step paced, viz off':<28} median {off['median']:7.1f} µs  p99 {off['p99']:7.1f}")
        print(f"{'filter step paced, viz on':<28} median {on['median']:7.1f} µs  p99 {on['p99']:7.1f}  x{s['paced_ratio']:.3f}")
        print(f"{'filter batch, viz off / on':<28} {s['batch_off_us']:.1f} / {s['batch_on_us']:.1f} µs per frame: "
              f"x{s['batch_ratio']:.3f}  ({s['frames_drawn']} frames drawn in all)")


def compare(a: dict, b: dict) -> None:
    for key in ("latency_us", "latency_viz_us"):
        if key in a and key in b:
            print(f"{key}: " + ", ".join(f"{p} {a[key][p]:.1f} -> {b[key][p]:.1f}" for p in ("median", "p95", "p99")))
    if "step" in a and "step" in b:
        for key in ("paced_ratio", "batch_ratio"):
            print(f"step {key}: {a['step'][key]:.3f} -> {b['step'][key]:.3f}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--plugin", default="index_finger", help="reference model (default index_finger)")
    parser.add_argument("--config", help="a model config YAML instead of --plugin")
    parser.add_argument("--seconds", type=float, default=10.0, help="stream duration in s (default 10)")
    parser.add_argument("--rate", type=float, default=480.0, help="frame rate in Hz (default 480)")
    parser.add_argument("--repeats", type=int, default=7, help="batch step-time repeats (default 7)")
    parser.add_argument("--no-viz", action="store_true", help="skip the MeshCat parts")
    parser.add_argument("--sources", default="", help="also the latency per live source, e.g. udp,lsl,qtm,natnet (the live extra)")
    parser.add_argument("--save", metavar="FILE", help="write the results as JSON")
    parser.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare two saved results and exit")
    args = parser.parse_args()
    if "lsl" in args.sources.split(",") and not os.environ.get("LSLAPICFG"):
        config = Path(tempfile.mkdtemp()) / "lsl_api.cfg"  # LSL discovery on this machine only (here and in the sender)
        config.write_text("[multicast]\nResolveScope = machine\n[lab]\nKnownPeers = {127.0.0.1}\n[log]\nlevel = -3\n")
        os.environ["LSLAPICFG"] = str(config)
    if args.compare:
        compare(*(json.loads(Path(p).read_text()) for p in args.compare))
        return 0
    results = run(args)
    report(results)
    if args.save:
        save_json(args.save, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
