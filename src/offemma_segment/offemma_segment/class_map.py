"""Class-id -> stage-1 group mappings (config/rellis_to_groups.yaml and the like).

Stage 1 speaks in four groups, in OFFSEG's order: 0 sky, 1 traversable, 2 non_traversable,
3 obstacle (offemma_msgs_py.legend.GROUPS). A network trained on another ontology (RELLIS-3D's
raw ids, say) needs a table that pools its classes into these groups; the same table turns a
RELLIS label image into ground truth for scoring and training.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from offemma_msgs_py.config import config_path, load_yaml
from offemma_msgs_py.legend import GROUPS

UNKNOWN = 255
"""Group (and training target) value of pixels that belong to no group."""

IDENTITY = 'groups'
"""`stage1.class_map` value for a network whose classes already are the four groups in order."""


@dataclass(frozen=True)
class ClassMap:
    """Lookup tables from a network's (or dataset's) class ids to groups and surfaces."""

    group_of: np.ndarray  # 256 uint8: class id -> group index, UNKNOWN if none
    surface_of: dict[int, str] = field(default_factory=dict)  # class id -> stage-2 label name
    names: dict[int, str] = field(default_factory=dict)
    source: str = ''

    def groups(self, class_ids: np.ndarray) -> np.ndarray:
        """Class-id image -> group-index image (UNKNOWN where unmapped)."""
        return self.group_of[np.clip(class_ids, 0, 255).astype(np.uint8)]


def identity_map() -> ClassMap:
    group_of = np.full(256, UNKNOWN, dtype=np.uint8)
    group_of[:len(GROUPS)] = np.arange(len(GROUPS), dtype=np.uint8)
    return ClassMap(group_of=group_of, names=dict(enumerate(GROUPS)), source=IDENTITY)


def load_class_map(path: str | os.PathLike[str]) -> ClassMap:
    """Read a mapping file (`groups: {group: [ids]}`, optional `surfaces`, `names`): a path,
    or a file of that name in config/.

    `groups` (the literal value) gives the identity map. Errors name the file and the entry.
    """
    if str(path) == IDENTITY:
        return identity_map()
    path = config_path(path)
    data = load_yaml(path)
    if not isinstance(data, dict) or not isinstance(data.get('groups'), dict):
        raise ValueError(f'{path}: a class map has a mapping `groups: {{group: [ids]}}`')
    group_of = np.full(256, UNKNOWN, dtype=np.uint8)
    seen: dict[int, str] = {}
    for group, ids in data['groups'].items():
        if group not in GROUPS:
            raise ValueError(f'{path}: unknown group {group!r} (groups: {", ".join(GROUPS)})')
        for class_id in _ids(path, group, ids):
            if class_id in seen:
                raise ValueError(f'{path}: class {class_id} is in both {seen[class_id]!r} '
                                 f'and {group!r}')
            seen[class_id] = group
            group_of[class_id] = GROUPS.index(group)
    surface_of: dict[int, str] = {}
    for surface, ids in (data.get('surfaces') or {}).items():
        for class_id in _ids(path, surface, ids):
            if seen.get(class_id) != 'traversable':
                raise ValueError(f'{path}: surface {surface!r} lists class {class_id}, '
                                 'which is not in the traversable group')
            surface_of[class_id] = str(surface)
    names = {int(k): str(v) for k, v in (data.get('names') or {}).items()}
    return ClassMap(group_of=group_of, surface_of=surface_of, names=names, source=str(path))


def _ids(path: str | os.PathLike[str], key: str, ids: object) -> list[int]:
    if not isinstance(ids, list) or not all(isinstance(i, int) and 0 <= i <= 255 for i in ids):
        raise ValueError(f'{path}: {key!r} must be a list of class ids 0-255, got {ids!r}')
    return list(ids)
