"""The Fast DDS transport offemma-graph's nodes get (see the README, Transport), ROS-free.

The replay's graph process and the launch file use the same environment, so that every
process of one graph talks over the same profile.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from offemma_msgs_py.config import config_dir
from offemma_planner.core.errors import UsageError

# Fast DDS profile the children get unless FASTRTPS_DEFAULT_PROFILES_FILE is already set:
# shared memory with segments that hold whole raw camera frames (see the README, Transport).
FASTDDS_PROFILE = 'fastdds_shm.xml'           # every peer on this host
FASTDDS_NETWORK_PROFILE = 'fastdds_udp.xml'   # peers on other hosts too


def transport_environment(env: Mapping[str, str]) -> dict[str, str]:
    """The variables to add to `env` for the graph's Fast DDS transport.

    Nothing when the user chose a profile. Otherwise, where discovery stays on this host
    (ROS_AUTOMATIC_DISCOVERY_RANGE unset or LOCALHOST), shared memory with segments that hold
    whole raw frames and LOCALHOST discovery: with that profile and Jazzy's default SUBNET
    discovery, raw frames arrived corrupt here ("sequence size exceeds remaining buffer").
    Where the user asked for discovery beyond the host (SUBNET, SYSTEM_DEFAULT), the UDP plus
    shared-memory profile, which peers on other hosts can reach.
    """
    if env.get('FASTRTPS_DEFAULT_PROFILES_FILE') or env.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        return {}
    discovery = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip().upper()
    local = discovery in ('', 'LOCALHOST')
    try:
        profile = config_dir() / (FASTDDS_PROFILE if local else FASTDDS_NETWORK_PROFILE)
    except FileNotFoundError:
        return {}
    if not profile.is_file():   # an install without it keeps Fast DDS's defaults
        return {}
    extra = {'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile)}
    if local:
        extra['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return extra


def child_environment(profile: str = 'auto') -> dict[str, str]:
    """The launcher's environment plus unbuffered output and the Fast DDS transport: the
    launch file's (vehicle_transport_environment), which changes nothing the user set. The
    replay pins its graph to this host before (transport_environment), so its children get
    the shared-memory profile and LOCALHOST discovery."""
    env = dict(os.environ)
    env['PYTHONUNBUFFERED'] = '1'
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    env.update(vehicle_transport_environment(env, profile))
    return env


#: The `dds_profile` choices of the launch file: auto picks by the discovery range.
DDS_PROFILES = {'auto': None, 'shm': FASTDDS_PROFILE, 'udp': FASTDDS_NETWORK_PROFILE,
                'none': ''}


def check_dds_profile(profile: str) -> str:
    """`profile` when it is one of DDS_PROFILES or a readable file; UsageError in one line
    otherwise (Fast DDS would only log that it cannot load it and go on with its defaults)."""
    if profile in DDS_PROFILES or Path(profile).is_file():
        return profile
    raise UsageError(f'dds_profile {profile!r}: neither {", ".join(DDS_PROFILES)} nor a '
                     'Fast DDS profile file that exists')


def vehicle_transport_environment(env: Mapping[str, str], profile: str = 'auto'
                                  ) -> dict[str, str]:
    """The launch file's transport on a vehicle network: nothing the user set is changed.

    ROS_AUTOMATIC_DISCOVERY_RANGE is honoured as it is (Jazzy's default SUBNET when unset:
    a camera driver or nav2 on another computer sees the nodes). A Fast DDS profile the
    environment names stays. Otherwise `profile`: auto (the default) gives the shared-memory
    profile where discovery is LOCALHOST and the UDP one (which peers on other hosts reach)
    for SUBNET or unset; shm or udp that one; none Fast DDS's defaults; any other value is a
    profile file's path."""
    if env.get('FASTRTPS_DEFAULT_PROFILES_FILE') or env.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        return {}
    name = DDS_PROFILES.get(profile, profile)
    if name is None:
        local = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip().upper() == 'LOCALHOST'
        name = FASTDDS_PROFILE if local else FASTDDS_NETWORK_PROFILE
    if not name:
        return {}
    if name in (FASTDDS_PROFILE, FASTDDS_NETWORK_PROFILE):
        try:
            path = config_dir() / name
        except FileNotFoundError:
            return {}
        if not path.is_file():
            return {}
        return {'FASTRTPS_DEFAULT_PROFILES_FILE': str(path)}
    return {'FASTRTPS_DEFAULT_PROFILES_FILE': name}
