#!/usr/bin/env python3
"""Raw camera frames between two processes: delivered fraction and latency per QoS/transport.

RELLIS-3D frames are 1920x1200 rgb8 (6.9 MB). This script publishes N such frames at a fixed
rate from a child process and receives them in this one, for each variant of reliability,
history depth and Fast DDS profile, and prints a Markdown table (medians over --repeats).

    .venv/bin/python bench/bench_transport.py [--frames 50] [--rate 10] [--repeats 3]
                                              [--variants NAME,...] [--json OUT]
    .venv/bin/python bench/bench_transport.py --graph --frames 20 --rate 2 [--repeats 3]

--graph measures the real graph instead: a camera process publishing frames and odometry,
offemma-graph (kinematic backend, one chain) with and without segment_node, every process on
the builtin or the SHM profile; frame published -> Path received, and how many frames the
planner skipped (by reason) or never saw.

It runs in its own DDS domain (ROS_DOMAIN_ID, default random 101-200) with localhost
discovery, so it never talks to a running graph. Latency is receive wall time minus the
header stamp the publisher set right before publish (one machine, one clock), so it
includes serialisation, transport and deserialisation into a Python message.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from offemma_msgs_py.stamps import sec_to_sec_nanosec, stamp_to_sec

REPO = Path(__file__).resolve().parents[1]
PROFILES = {
    'builtin': None,
    'shm': REPO / 'config' / 'fastdds_shm.xml',
    'udp': REPO / 'config' / 'fastdds_udp.xml',
}


@dataclass(frozen=True)
class Variant:
    name: str
    reliability: str            # reliable | best_effort
    depth: int
    pub_profile: str            # key of PROFILES
    sub_profile: str
    sub_reliability: str | None = None   # default: as the publisher
    sub_depth: int | None = None


VARIANTS = [
    Variant('builtin-best-effort-1', 'best_effort', 1, 'builtin', 'builtin'),
    Variant('builtin-reliable-1', 'reliable', 1, 'builtin', 'builtin'),
    Variant('builtin-reliable-10', 'reliable', 10, 'builtin', 'builtin'),
    Variant('udp-bigbuf-reliable-1', 'reliable', 1, 'udp', 'udp'),
    Variant('shm-best-effort-1', 'best_effort', 1, 'shm', 'shm'),
    Variant('shm-reliable-1', 'reliable', 1, 'shm', 'shm'),
    # A stock subscriber (no profile, `ros2 topic echo`'s reliable depth 10) of a graph node.
    Variant('shm-pub-to-stock-echo', 'reliable', 1, 'shm', 'builtin', 'reliable', 10),
    Variant('shm-pub-to-stock-best-effort', 'reliable', 1, 'shm', 'builtin', 'best_effort', 1),
]


def _role_env(profile: str, domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)
    env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
    env.pop('FASTDDS_DEFAULT_PROFILES_FILE', None)
    path = PROFILES[profile]
    if path is not None:
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(path)
    return env


def _qos(reliability: str, depth: int) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=(ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=DurabilityPolicy.VOLATILE)


def _latency_summary(latencies: list[float]) -> dict[str, float]:
    """How many arrived, and their median and p95 latency (ms) when any did."""
    result = {'received': float(len(latencies))}
    if latencies:
        ordered = sorted(latencies)
        result['median_ms'] = statistics.median(ordered)
        result['p95_ms'] = ordered[min(len(ordered) - 1, round(0.95 * (len(ordered) - 1)))]
    return result


def run_publisher(args: argparse.Namespace) -> int:
    """Child role: wait for the subscriber, publish the frames, linger for retransmissions."""
    import numpy as np
    import rclpy
    from sensor_msgs.msg import Image

    rclpy.init()
    node = rclpy.create_node('bench_transport_pub')
    pub = node.create_publisher(Image, 'bench/image', _qos(args.reliability, args.depth))
    deadline = time.monotonic() + 15.0
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    if pub.get_subscription_count() < 1:
        print('publisher: no subscriber matched', file=sys.stderr)
        return 3
    time.sleep(0.5)   # let the reliable reader proxy settle
    msg = Image(height=args.height, width=args.width, encoding='rgb8', is_bigendian=0,
                step=args.width * 3)
    pixels = np.random.default_rng(0).integers(0, 256, (args.height, args.width, 3), np.uint8)
    msg.data = pixels.tobytes()
    msg.header.frame_id = 'camera'
    period = 1.0 / args.rate
    start = time.monotonic()
    for i in range(args.frames):
        target = start + i * period
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec_to_sec_nanosec(time.time())
        pub.publish(msg)
    time.sleep(1.5)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def run_subscriber(args: argparse.Namespace) -> int:
    """Child role: receive until the publisher is done (--linger s of silence), print JSON."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image

    rclpy.init()
    node = rclpy.create_node('bench_transport_sub')
    latencies: list[float] = []
    last = [time.monotonic()]

    def on_image(msg: Image) -> None:
        latencies.append((time.time() - stamp_to_sec(msg.header.stamp)) * 1000.0)
        last[0] = time.monotonic()

    node.create_subscription(Image, 'bench/image', on_image, _qos(args.reliability, args.depth))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    # The parent writes a line on stdin when the publisher has exited.
    import select
    done = False
    while not done or time.monotonic() - last[0] < 0.5:
        executor.spin_once(timeout_sec=0.02)
        if not done and select.select([sys.stdin], [], [], 0)[0]:
            sys.stdin.readline()
            done = True
            last[0] = time.monotonic()
    print(json.dumps(latencies), flush=True)
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown()
    return 0


def run_variant(variant: Variant, args: argparse.Namespace, domain: int) -> dict[str, float]:
    """One measurement: subscriber and publisher each in a child process of its own.

    Fast DDS reads its XML profile once per process, so each side gets a fresh process
    with its own FASTRTPS_DEFAULT_PROFILES_FILE.
    """
    common = ['--frames', str(args.frames), '--rate', str(args.rate), '--width',
              str(args.width), '--height', str(args.height)]
    sub = subprocess.Popen(
        [sys.executable, __file__, '--role', 'sub', *common,
         '--reliability', variant.sub_reliability or variant.reliability,
         '--depth', str(variant.sub_depth or variant.depth)],
        env=_role_env(variant.sub_profile, domain), stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, text=True)
    pub = subprocess.Popen(
        [sys.executable, __file__, '--role', 'pub', *common,
         '--reliability', variant.reliability, '--depth', str(variant.depth)],
        env=_role_env(variant.pub_profile, domain))
    try:
        pub_rc = pub.wait(timeout=120)
        out, _ = sub.communicate('done\n', timeout=60)
    finally:
        for child in (pub, sub):
            if child.poll() is None:
                child.kill()
                child.wait()
    latencies = json.loads(out.strip().splitlines()[-1]) if out.strip() else []
    return {'sent': float(args.frames), 'publisher_rc': float(pub_rc),
            **_latency_summary(latencies)}

# A default participant profile that is exactly Fast DDS's builtin transports: given to the
# graph's nodes for the "builtin" graph variant (offemma-graph keeps a profile that is set).
BUILTIN_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="builtin_transports" is_default_profile="true"><rtps/></participant>
</profiles>
"""


def run_graph_probe(args: argparse.Namespace) -> int:
    """Child role for --graph: the vehicle (camera + odometry) and a Path listener.

    Publishes odometry at 20 Hz and camera frames at --rate, and prints, as JSON, the
    latency from publishing each frame to receiving the Path stamped with it.
    """
    import numpy as np
    import rclpy
    from nav_msgs.msg import Odometry, Path
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    from offemma_msgs_py import decode_reasoning
    from offemma_msgs_py.qos import IMAGE_QOS, ODOMETRY_QOS, PLAN_QOS

    rclpy.init()
    node = rclpy.create_node('bench_graph_probe')
    camera = node.create_publisher(Image, '/pylon_camera_node/image_raw', IMAGE_QOS)
    odom = node.create_publisher(Odometry, '/odometry/filtered', ODOMETRY_QOS)
    sent: dict[tuple[int, int], float] = {}
    latencies: list[float] = []

    def on_path(msg: Path) -> None:
        key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        if key in sent:
            latencies.append((time.monotonic() - sent.pop(key)) * 1000.0)

    node.create_subscription(Path, 'offemma/planner/path', on_path, PLAN_QOS)
    records: dict[str, int] = {}
    stamps = set()

    def on_record(msg: String) -> None:
        record = decode_reasoning(msg.data)
        stamps.add(record['stamp'])
        reason = str(record['failure']).split(':', 1)[0] if record['failure'] else 'planned'
        records[reason] = records.get(reason, 0) + 1

    node.create_subscription(String, 'offemma/planner/reasoning', on_record, PLAN_QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    deadline = time.monotonic() + 60
    while camera.get_subscription_count() < 1 or odom.get_subscription_count() < 1:
        executor.spin_once(timeout_sec=0.05)
        if time.monotonic() > deadline:
            print('graph probe: graph did not subscribe', file=sys.stderr)
            return 3
    msg = Image(height=args.height, width=args.width, encoding='rgb8', is_bigendian=0,
                step=args.width * 3)
    # A scene-like frame (sky, ground, a stripe) so that the segmenter has work to do.
    pixels = np.zeros((args.height, args.width, 3), np.uint8)
    pixels[: args.height // 3] = (90, 140, 230)
    pixels[args.height // 3:] = (110, 90, 60)
    pixels[args.height // 2:, args.width // 3: args.width // 2] = (40, 120, 40)
    msg.data = pixels.tobytes()
    msg.header.frame_id = 'camera'
    base = 1000.0
    start = time.monotonic()
    next_odom = start
    next_frame = start + 1.0   # one second of odometry before the first frame
    frames = 0
    odometry = Odometry()
    odometry.header.frame_id = 'odom'
    odometry.twist.twist.linear.x = 2.0
    odometry.pose.pose.orientation.w = 1.0
    end_of_frames = None
    while True:
        now = time.monotonic()
        if now >= next_odom and (end_of_frames is None or now < end_of_frames):
            odometry.header.stamp.sec, odometry.header.stamp.nanosec = sec_to_sec_nanosec(
                base + (now - start))
            odometry.pose.pose.position.x = 2.0 * (now - start)
            odom.publish(odometry)
            next_odom += 0.05
        if frames < args.frames and now >= next_frame:
            # odometry already covers the frame stamp
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec_to_sec_nanosec(
                base + (now - start) - 0.05)
            sent[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = time.monotonic()
            camera.publish(msg)
            frames += 1
            next_frame += 1.0 / args.rate
            if frames == args.frames:
                end_of_frames = now + 5.0
        if end_of_frames is not None and (now > end_of_frames
                                          or (not sent and len(stamps) >= frames)):
            break
        executor.spin_once(timeout_sec=0.005)
    print(json.dumps({'latencies': latencies, 'records': records}), flush=True)
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown()
    return 0


def run_graph_variant(profile: str, segment: bool, args: argparse.Namespace,
                      domain: int, tmp: Path) -> dict[str, float]:
    """offemma-graph (kinematic backend, 1 chain) with every process on one profile."""
    if profile == 'builtin':
        xml = tmp / 'builtin.xml'
        xml.write_text(BUILTIN_XML)
    else:
        xml = PROFILES[profile]
    env = _role_env(profile, domain)
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(xml)
    env['PYTHONUNBUFFERED'] = '1'
    graph_args = [sys.executable, '-m', 'offemma_planner.launcher.graph', '--backend', 'kinematic',
                  '--set', 'planner_node:samples=1', '--log-level', 'warn']
    if not segment:
        graph_args += ['--no-segment', '--set', 'planner_node:visual_prompt=raw']
    graph = subprocess.Popen(graph_args, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    try:
        assert graph.stdout is not None
        for line in graph.stdout:
            if 'all nodes started' in line:
                break
        else:
            raise RuntimeError('offemma-graph exited before it was ready')
        probe = subprocess.run(
            [sys.executable, __file__, '--role', 'graphprobe', '--frames', str(args.frames),
             '--rate', str(args.rate), '--width', str(args.width), '--height',
             str(args.height)], env=env, stdout=subprocess.PIPE, text=True, timeout=300,
            check=False)
    finally:
        graph.send_signal(signal.SIGINT)
        try:
            graph.wait(timeout=30)
        except subprocess.TimeoutExpired:
            graph.kill()
            graph.wait()
    lines = probe.stdout.strip().splitlines()
    answer = json.loads(lines[-1]) if lines else {'latencies': [], 'records': {}}
    result = {'sent': float(args.frames),
              'no_record': float(args.frames - sum(answer['records'].values())),
              **_latency_summary(answer['latencies'])}
    result.update({f'record_{k}': float(v) for k, v in answer['records'].items()})
    return result


def graph_main(args: argparse.Namespace, domain: int) -> int:
    import tempfile

    runs: dict[str, list[dict[str, float]]] = {}
    cases = [(p, seg) for seg in (True, False) for p in ('builtin', 'shm')]
    with tempfile.TemporaryDirectory() as tmp:
        for profile, segment in cases:
            name = f'{"camera-segment-planner" if segment else "camera-planner"} {profile}'
            for _ in range(args.repeats):
                result = run_graph_variant(profile, segment, args, domain, Path(tmp))
                runs.setdefault(name, []).append(result)
                print(f'{name}: {json.dumps(result)}', file=sys.stderr, flush=True)
    print(f'\nGraph: camera frame published -> Path received, {args.frames} frames '
          f'{args.width}x{args.height} rgb8 at {args.rate:g} Hz, kinematic backend, 1 chain, '
          f'median of {args.repeats} runs\n')
    print('| graph | Fast DDS profile (all processes) | paths | frames with no record '
          '(lost before the planner) | latency median ms | latency p95 ms |')
    print('|---|---|---|---|---|---|')
    for name, results in runs.items():
        graph_name, profile = name.split(' ')
        delivered = statistics.median(r['received'] for r in results)
        med = [r['median_ms'] for r in results if 'median_ms' in r]
        p95 = [r['p95_ms'] for r in results if 'p95_ms' in r]
        lost = statistics.median(r['no_record'] for r in results)
        print(f'| {graph_name} | {profile} | {delivered:.0f}/{args.frames} | {lost:.0f} | '
              + (f'{statistics.median(med):.1f} | {statistics.median(p95):.1f} |'
                 if med else '- | - |'))
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--role', choices=('bench', 'pub', 'sub', 'graphprobe'), default='bench',
                        help=argparse.SUPPRESS)
    parser.add_argument('--frames', type=int, default=50)
    parser.add_argument('--rate', type=float, default=10.0)
    parser.add_argument('--width', type=int, default=1920)
    parser.add_argument('--height', type=int, default=1200)
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--variants', default='',
                        help='comma-separated variant names (default all): '
                        + ', '.join(v.name for v in VARIANTS))
    parser.add_argument('--reliability', default='reliable', help=argparse.SUPPRESS)
    parser.add_argument('--depth', type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument('--json', type=Path, help='also write all runs as JSON here')
    parser.add_argument('--graph', action='store_true',
                        help='measure camera -> Path through offemma-graph instead '
                        '(builtin vs shm profile, with and without segment_node)')
    args = parser.parse_args(argv)
    if args.role == 'pub':
        return run_publisher(args)
    if args.role == 'sub':
        return run_subscriber(args)
    if args.role == 'graphprobe':
        return run_graph_probe(args)

    domain = int(os.environ.get('BENCH_ROS_DOMAIN_ID', random.randint(101, 200)))
    if args.graph:
        return graph_main(args, domain)
    wanted = [v for v in VARIANTS if not args.variants or v.name in args.variants.split(',')]
    if not wanted:
        parser.error(f'no variant named {args.variants!r}')
    runs: dict[str, list[dict[str, float]]] = {}
    for variant in wanted:
        for _ in range(args.repeats):
            result = run_variant(variant, args, domain)
            runs.setdefault(variant.name, []).append(result)
            print(f'{variant.name}: {json.dumps(result)}', file=sys.stderr, flush=True)

    print(f'\n{args.frames} frames {args.width}x{args.height} rgb8 at {args.rate:g} Hz, '
          f'median of {args.repeats} runs\n')
    print('| variant | reliability pub/sub | depth pub/sub | profile pub/sub | delivered '
          '| latency median ms | latency p95 ms |')
    print('|---|---|---|---|---|---|---|')
    for variant in wanted:
        results = runs[variant.name]
        delivered = statistics.median(r['received'] for r in results)
        med = [r['median_ms'] for r in results if 'median_ms' in r]
        p95 = [r['p95_ms'] for r in results if 'p95_ms' in r]
        print(f'| {variant.name} | {variant.reliability}/'
              f'{variant.sub_reliability or variant.reliability} | {variant.depth}/'
              f'{variant.sub_depth or variant.depth} | {variant.pub_profile}/'
              f'{variant.sub_profile} | {delivered:.0f}/{args.frames} | '
              + (f'{statistics.median(med):.1f} | {statistics.median(p95):.1f} |'
                 if med else '- | - |'))
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
