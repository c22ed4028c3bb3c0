"""Serial link benchmark: frames/s the host decodes, and the host latency from a frame's arrival to its
published sample (median, p99).

1. Decoder capacity (CPU-bound, no I/O): :class:`FrameDecoder` fed a stream of SAMPLE frames, in
   4 KiB reads and one frame per read (the serial backend's read pattern at low rates).
2. Live, per (rate, baud) run: the MCU emulator in this process on a pty (it notes when each SAMPLE's
   last byte was written, ``time.time_ns``), the valve_driver as its own process with
   ``backend:=serial``, and a subscriber process on /rig/raw. The latency of a sample is its
   RawSample ``header.stamp`` (the driver's clock right before it publishes) minus the write time
   of its SAMPLE frame: pty transfer + read + decode + queue + executor wake-up + message build.
   Both clocks are the same system clock. The rate is the SAMPLE frames decoded and published per
   second; the backend's own arrival-to-poll percentiles (its diagnostics) are printed too.

    .venv/bin/python bench/serial.py [--seconds 10] [--runs 100:115200 1000:1000000]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(200 + os.getpid() % 30))

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from spanmorph_ros.config_files import default_config  # noqa: E402
from spanmorph_ros.core.plant.rig import Rig  # noqa: E402
from spanmorph_ros.core.protocol import Direction, FrameDecoder, Sample, encode  # noqa: E402
from spanmorph_ros.mcu.emulator import BoardParams, Emulator  # noqa: E402


def decoder_capacity(frames: int = 200_000) -> list[tuple[str, float]]:
    """Frames decoded per second of one core: (read pattern, frames/s)."""
    wire = [encode(Sample(k * 1000 & 0xFFFF_FFFF, k, (512, 300), (100, 200, 1023, k & 1023)), k & 0xFF)
            for k in range(frames)]
    stream = b"".join(wire)
    out = []
    for name, chunks in (("4 KiB reads", [stream[i:i + 4096] for i in range(0, len(stream), 4096)]),
                         ("one frame per read", wire)):
        decoder = FrameDecoder(Direction.TO_HOST)
        start = time.perf_counter()
        for chunk in chunks:
            decoder.feed(chunk)
        elapsed = time.perf_counter() - start
        assert decoder.stats.frames_good == frames
        out.append((name, frames / elapsed))
    return out


def subscribe() -> None:
    """Child mode: print one JSON line per /rig/raw sample and the driver's backend values until SIGINT."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from spanmorph_msgs.msg import RawSample

    rclpy.init()
    node = Node("serial_bench_probe")
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))

    def on_raw(msg: RawSample) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        print(json.dumps({"seq": msg.seq, "stamp": stamp}))

    def on_diag(msg: DiagnosticArray) -> None:
        for s in msg.status:
            if s.name == "valve_driver: backend":
                print(json.dumps({"level": s.level[0],
                                  "values": {kv.key: kv.value for kv in s.values}}))

    node.create_subscription(RawSample, "/rig/raw", on_raw, 1000)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    while not stop:
        executor.spin_once(timeout_sec=0.05)
    sys.stdout.flush()
    node.destroy_node()
    rclpy.try_shutdown()


def live(rate: int, baud: int, seconds: float) -> dict[str, float]:
    """One live run; returns the figures."""
    with tempfile.TemporaryDirectory() as tmp:
        link = Path(tmp) / "board"
        emulator = Emulator(Rig.from_yaml(default_config()), BoardParams(baudrate=baud), link=link)
        emulator.start()
        out = open(Path(tmp) / "probe.jsonl", "w+")
        probe = subprocess.Popen([sys.executable, __file__, "--subscriber"], stdout=out, text=True)
        driver = subprocess.Popen([sys.executable, "-m", "spanmorph_ros.nodes.valve_driver", "--ros-args",
                                   "-p", "backend:=serial", "-p", f"serial.port:={link}",
                                   "-p", f"serial.baudrate:={baud}", "-p", f"sample_rate:={rate}"], cwd=REPO)
        try:
            emulator.wait_for("hello", timeout=20.0)  # the driver is up (the probe started before it)
            time.sleep(1.0)  # warm-up: discovery, first diagnostics
            start = len(emulator.written)
            time.sleep(seconds)
            written = list(emulator.written)[start:]
        finally:
            driver.send_signal(signal.SIGINT)
            driver.wait(timeout=10.0)
            probe.send_signal(signal.SIGINT)
            probe.wait(timeout=10.0)
            out.seek(0)
            lines = out.read().splitlines()
            out.close()
            emulator.stop()
    stamps: dict[int, int] = {}
    diags = []
    for line in lines:
        record = json.loads(line)
        if "seq" in record:
            stamps[record["seq"]] = record["stamp"]
        elif "values" in record:
            diags.append(record)
    # the first session: the driver's seq is the board's sample_seq + 1
    latency = sorted((stamps[seq + 1] - t) * 1e-6 for seq, t in written if seq + 1 in stamps)
    v1 = diags[-1]["values"]
    return {"samples": len(written), "published": len(latency), "frames_per_s": len(latency) / seconds,
            "p50_ms": statistics.median(latency), "p99_ms": latency[int(0.99 * (len(latency) - 1))],
            "max_ms": latency[-1], "poll_p50_ms": float(v1["latency_p50_ms"]),
            "poll_p99_ms": float(v1["latency_p99_ms"]), "crc_errors": int(v1["crc_errors"])}


def main() -> None:
    """Parse options, run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0, help="measured time per live run [s]")
    parser.add_argument("--runs", nargs="*", default=["100:115200", "1000:1000000"], metavar="RATE:BAUD",
                        help="live runs: sample rate [Hz] and baud rate (default: %(default)s)")
    parser.add_argument("--subscriber", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.subscriber:
        subscribe()
        return
    for name, fps in decoder_capacity():
        print(f"decoder, {name}: {fps:,.0f} SAMPLE frames/s ({1e6 / fps:.1f} us per frame)")
    for run in args.runs:
        rate, baud = (int(x) for x in run.split(":"))
        r = live(rate, baud, args.seconds)
        print(f"live {rate} Hz at {baud} baud, {args.seconds:g} s: {r['frames_per_s']:.1f} frames/s decoded "
              "and published, "
              f"{r['published']}/{r['samples']} samples published, {r['crc_errors']} CRC errors; latency "
              f"frame written -> sample published: median {r['p50_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, "
              f"max {r['max_ms']:.3f} ms; backend arrival -> poll: median {r['poll_p50_ms']:.3f} ms, "
              f"p99 {r['poll_p99_ms']:.3f} ms")


if __name__ == "__main__":
    main()
