"""Where the project's config/ lives and how its files are read.

Order: $OFFEMMA_CONFIG_DIR, the repository's config/ (editable install, tests), then the
share/offemma_msgs_py/config of an installed (colcon or pip) package, then the ament index.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import yaml

_MARKER = 'legend.yaml'


def config_dir() -> Path:
    """The config directory; raises FileNotFoundError saying where it looked."""
    tried: list[Path] = []
    env = os.environ.get('OFFEMMA_CONFIG_DIR')
    if env:
        tried.append(Path(env))
    here = Path(__file__).resolve()
    for parent in here.parents:
        # the repository's config/ for an editable install; the share/ that colcon
        # (install/<pkg>/share/...) or pip (<prefix>/share/...) fills from data_files
        tried.append(parent / 'config')
        tried.append(parent / 'share' / 'offemma_msgs_py' / 'config')
    tried.append(Path(sys.prefix) / 'share' / 'offemma_msgs_py' / 'config')
    try:
        from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415 - colcon only

        tried.append(Path(get_package_share_directory('offemma_msgs_py')) / 'config')
    except Exception:  # noqa: BLE001 - ament index absent or package not registered
        pass
    for candidate in tried:
        if (candidate / _MARKER).is_file():
            return candidate
    raise FileNotFoundError(
        'OFF-EMMA config directory not found; set OFFEMMA_CONFIG_DIR. Looked in: '
        + ', '.join(str(p) for p in tried))


def config_path(name: str | os.PathLike[str]) -> Path:
    """A file of the config directory (`legend.yaml`, `prompts/offroad.yaml`) or one the user
    names by path (absolute, `./my.yaml`, `../x.yaml`, or `sub/my.yaml` when the config
    directory has no such file).

    A bare name is never looked up in the working directory: a legend.yaml or params file
    lying where `ros2 launch` happens to be started must not replace the installed one.
    FileNotFoundError (what every caller handles) when there is no such file, saying so when
    the name is a directory rather than missing.
    """
    text = os.fspath(name)
    path = Path(text)
    separators = [sep for sep in (os.sep, os.altsep) if sep]
    has_folder = any(sep in text for sep in separators)
    relative_marks = tuple(dots + sep for sep in separators for dots in ('.', '..'))
    explicit = path.is_absolute() or text.startswith(relative_marks)
    if not explicit:
        candidate = config_dir() / path
        if candidate.is_file():
            return candidate
        if candidate.is_dir():
            raise FileNotFoundError(f'config file {text!r} is a directory, not a file')
        if not has_folder:
            hint = f' (for the file in this directory, give ./{text})' if path.is_file() else ''
            raise FileNotFoundError(f'config file {text!r} not found in {config_dir()}{hint}')
    if path.is_file():
        return path
    if path.is_dir():
        raise FileNotFoundError(f'config file {text!r} is a directory, not a file')
    where = '' if explicit else f' (nor in {config_dir()})'
    raise FileNotFoundError(f'config file {text!r} not found{where}')


def load_yaml(name: str | os.PathLike[str]) -> Any:
    """Parse a YAML file from config_path(name); every error (unreadable, not UTF-8, not
    YAML) is a ValueError whose one line names the file."""
    path = config_path(name)
    try:
        with open(path, encoding='utf-8') as stream:
            return yaml.safe_load(stream)
    except UnicodeDecodeError as exc:
        raise ValueError(f'{path}: not UTF-8 text (byte {exc.start}: '
                         f'0x{exc.object[exc.start]:02x})') from exc
    except yaml.YAMLError as exc:
        raise ValueError(f'{path}: not valid YAML: {" ".join(str(exc).split())}') from exc
    except OSError as exc:
        raise ValueError(f'{path}: cannot be read: {exc.strerror or exc}') from exc


DEFAULT_PARAMS_FILE = 'offemma.params.yaml'


def load_node_params(node_name: str, params_file: str | os.PathLike[str] | None = None,
                     namespace: str = '') -> dict[str, Any]:
    """The ros__parameters a params file gives a node, as `--params-file` would apply them.

    Honours the `/**` wildcard, `/**/node` (the node in any namespace: the shipped file's
    sections, which rcl applies under `-r __ns:=/car1` too) and fully qualified names
    (`/ns/node`); later, more specific entries win. Nested dicts are flattened to dotted
    names, as ROS 2 does.
    """
    data = load_yaml(params_file or DEFAULT_PARAMS_FILE) or {}
    if not isinstance(data, dict):
        raise ValueError(f'{params_file}: a params file maps node names to ros__parameters')
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    keys = ['/**', '**', f'/**/{node_name}', node_name, f'/{node_name}', f'{ns}/{node_name}']
    params: dict[str, Any] = {}
    for key in keys:
        entry = data.get(key)
        if isinstance(entry, dict) and isinstance(entry.get('ros__parameters'), dict):
            params.update(_flatten(entry['ros__parameters']))
    return params


def _flatten(tree: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat
