"""The colour legend of the visual prompt, read from config/legend.yaml.

One file says, for every label the segmenter can output, its id, colour, broad group and
what it means for driving; the segmenter paints with it and the planner explains it to the
model, so the two can never disagree.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from .config import load_yaml

GROUPS = ('sky', 'traversable', 'non_traversable', 'obstacle')


@dataclass(frozen=True)
class Label:
    id: int
    name: str
    color: tuple[int, int, int]
    group: str | None
    meaning: str
    colour_name: str


@dataclass(frozen=True)
class Legend:
    labels: tuple[Label, ...]

    def by_name(self, name: str) -> Label:
        for label in self.labels:
            if label.name == name:
                return label
        raise KeyError(f'no label {name!r} in the legend (have: '
                       f'{", ".join(label.name for label in self.labels)})')

    def by_id(self, label_id: int) -> Label:
        for label in self.labels:
            if label.id == label_id:
                return label
        raise KeyError(f'no label with id {label_id} in the legend')

    @cached_property
    def palette(self) -> np.ndarray:
        """256x3 uint8 lookup table: label id -> RGB (unknown ids black); built once, read-only."""
        lut = np.zeros((256, 3), dtype=np.uint8)
        for label in self.labels:
            lut[label.id] = label.color
        lut.flags.writeable = False
        return lut

    def colorize(self, label_ids: np.ndarray) -> np.ndarray:
        """HxW label ids -> HxWx3 RGB mask. uint8 ids go through OpenCV's LUT, the same
        colours as indexing the palette in a fifth of the time (0.4 against 2.4 ms for the
        segmenter's 320x200 labels, each frame)."""
        ids = np.asarray(label_ids)
        if ids.dtype != np.uint8 or ids.ndim != 2 or ids.size == 0:
            return self.palette[ids]
        return cv2.LUT(cv2.merge((ids, ids, ids)), self._palette_lut)

    @cached_property
    def _palette_lut(self) -> np.ndarray:
        """The palette as cv2.LUT takes it for three channels: 256x1x3."""
        return np.ascontiguousarray(self.palette.reshape(256, 1, 3))

    def prompt_text(self) -> str:
        """One line per label, for the model: which colour means what."""
        return '\n'.join(f'- {label.colour_name} (RGB {label.color[0]},{label.color[1]},'
                         f'{label.color[2]}): {label.name.replace("_", " ")}. {label.meaning}'
                         for label in self.labels if label.meaning)


def load_legend(path: str | os.PathLike[str] = 'legend.yaml') -> Legend:
    """Read and check a legend file: unique ids 0-255, unique colours, known groups."""
    data = load_yaml(path)
    if not isinstance(data, dict) or not isinstance(data.get('labels'), list):
        raise ValueError(f'{path}: a legend has a list `labels`')
    labels = []
    for entry in data['labels']:
        try:
            color = tuple(int(c) for c in entry['color'])
            label = Label(id=int(entry['id']), name=str(entry['name']), color=color,  # type: ignore[arg-type]
                          group=entry.get('group'), meaning=str(entry.get('meaning', '')),
                          colour_name=str(entry.get('colour_name', entry['name'])))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f'{path}: bad legend entry {entry!r}: {exc}') from exc
        if len(label.color) != 3 or not all(0 <= c <= 255 for c in label.color):
            raise ValueError(f'{path}: label {label.name!r} colour must be three 0-255 values')
        if not 0 <= label.id <= 255:
            raise ValueError(f'{path}: label {label.name!r} id must be 0-255')
        if label.group is not None and label.group not in GROUPS:
            raise ValueError(f'{path}: label {label.name!r} group {label.group!r} not in {GROUPS}')
        labels.append(label)
    if len({label.id for label in labels}) != len(labels):
        raise ValueError(f'{path}: label ids must be unique')
    if len({label.color for label in labels}) != len(labels):
        raise ValueError(f'{path}: label colours must be unique')
    return Legend(tuple(labels))
