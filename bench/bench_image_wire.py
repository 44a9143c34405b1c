#!/usr/bin/env python3
"""What one 1920x1200 rgb8 frame costs to serialise, deserialise and take off the wire.

Two tables, medians of --repeats:
- in this process: rclpy's own serialize_message/deserialize_message of a sensor_msgs/Image
  against offemma_msgs_py.image_wire (encode_image, decode_image);
- between two processes (the shared-memory profile, config/fastdds_shm.xml): CPU per frame
  of a process publishing image_wire bytes and of one taking them from a raw subscription
  at --rate Hz, with glibc's default thresholds and with keep_large_buffers.

    .venv/bin/python bench/bench_image_wire.py [--frames 30] [--rate 10] [--repeats 3]

It runs in its own DDS domain (ROS_DOMAIN_ID, default random 101-200) with localhost
discovery, so it never talks to a running graph.
"""

from __future__ import annotations

import argparse
import os
import platform
import random
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
TOPIC = '/bench_image_wire/image'
HEIGHT, WIDTH = 1200, 1920


def median_ms(action: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        action()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def in_process(repeats: int) -> list[tuple[str, float, float]]:
    """(codec, serialise ms, deserialise ms) for one frame."""
    import numpy as np
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image

    from offemma_msgs_py import make_header, numpy_to_image, rclpy_types
    from offemma_msgs_py.image_wire import decode_image, encode_image

    types = rclpy_types()
    pixels = np.random.default_rng(0).integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    header = make_header(types, 1.0, 'camera')
    message = numpy_to_image(types, pixels, 'rgb8', header)
    raw = serialize_message(message)
    return [
        ('rclpy serialize_message / deserialize_message',
         median_ms(lambda: serialize_message(message), repeats),
         median_ms(lambda: deserialize_message(raw, Image), repeats)),
        ('image_wire encode_image / decode_image',
         median_ms(lambda: encode_image(pixels, 'rgb8', header), repeats),
         median_ms(lambda: decode_image(raw, types), repeats)),
    ]


def child(role: str, frames: int, rate: float, keep: bool) -> None:
    """One side of the two-process run; prints its CPU ms per frame."""
    import numpy as np
    import rclpy
    from sensor_msgs.msg import Image

    from offemma_msgs_py import make_header, rclpy_types
    from offemma_msgs_py.image_wire import encode_image
    from offemma_msgs_py.memory import keep_large_buffers
    from offemma_msgs_py.qos import IMAGE_QOS

    if keep:
        keep_large_buffers()
    rclpy.init()
    node = rclpy.create_node(f'bench_image_wire_{role}')
    if role == 'pub':
        publisher = node.create_publisher(Image, TOPIC, IMAGE_QOS)
        types = rclpy_types()
        pixels = np.random.default_rng(1).integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
        while publisher.get_subscription_count() == 0:
            rclpy.spin_once(node, timeout_sec=0.1)
        time.sleep(1.0)
        start = time.process_time()
        for i in range(frames):
            publisher.publish(encode_image(pixels, 'rgb8', make_header(types, float(i), 'cam')))
            time.sleep(1.0 / rate)
        print((time.process_time() - start) / frames * 1e3, flush=True)
        time.sleep(2.0)
    else:
        received: list[float] = []

        def on_frame(_raw: bytes) -> None:
            received.append(time.process_time())

        node.create_subscription(Image, TOPIC, on_frame, IMAGE_QOS, raw=True)
        deadline = time.monotonic() + 30.0 + frames / rate
        while len(received) < frames and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        per_frame = (received[-1] - received[0]) / (len(received) - 1) * 1e3 \
            if len(received) > 1 else float('nan')
        print(f'{per_frame} {len(received)}', flush=True)
    node.destroy_node()
    rclpy.shutdown()


def two_processes(frames: int, rate: float, keep: bool) -> tuple[float, float, int]:
    """(publisher CPU ms/frame, subscriber CPU ms/frame, frames received)."""
    command = [sys.executable, __file__, '--child', '', '--frames', str(frames),
               '--rate', str(rate)] + (['--keep'] if keep else [])
    command[3] = 'sub'
    sub = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    time.sleep(2.0)
    command[3] = 'pub'
    pub = subprocess.run(command, capture_output=True, text=True, check=True, timeout=300)
    out, _ = sub.communicate(timeout=300)
    sub_ms, received = out.split()
    return float(pub.stdout.split()[0]), float(sub_ms), int(received)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--frames', type=int, default=30, help='frames per two-process run')
    parser.add_argument('--rate', type=float, default=10.0, help='frames per second (10)')
    parser.add_argument('--repeats', type=int, default=3, help='runs per row (3)')
    parser.add_argument('--child', default='', help=argparse.SUPPRESS)
    parser.add_argument('--keep', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.frames < 2 or args.rate <= 0 or args.repeats < 1:
        parser.error('--frames must be >= 2, --rate > 0, --repeats >= 1')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.Random(os.getpid()).randint(101, 200)))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE',
                          str(REPO / 'config' / 'fastdds_shm.xml'))
    if args.child:
        child(args.child, args.frames, args.rate, args.keep)
        return 0
    load = os.getloadavg()[0]
    print(f'1920x1200 rgb8 (6.9 MB); {platform.machine()}, {os.cpu_count()} CPUs, '
          f'load average {load:.1f}; medians of {args.repeats}\n')
    print('| in one process | serialise ms | deserialise ms |\n| --- | ---: | ---: |')
    for codec, ser, de in in_process(max(5, 5 * args.repeats)):
        print(f'| {codec} | {ser:.1f} | {de:.2f} |')
    print(f'\n| {args.frames} frames at {args.rate:g} Hz, raw subscription | publisher CPU ms '
          f'per frame | subscriber CPU ms per frame | received |\n| --- | ---: | ---: | ---: |')
    for keep in (False, True):
        runs = [two_processes(args.frames, args.rate, keep) for _ in range(args.repeats)]
        name = 'keep_large_buffers' if keep else "glibc's default thresholds"
        print(f'| {name} | {statistics.median(r[0] for r in runs):.1f} | '
              f'{statistics.median(r[1] for r in runs):.1f} | '
              f'{min(r[2] for r in runs)}/{args.frames} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
