"""Stage 2: split the traversable region into surfaces by colour clustering.

OFFSEG blanks the non-traversable pixels, runs k-means on raw RGB and assumes that cluster 0
is the blanked region, which k-means does not promise. Here only traversable pixels enter the
clustering, in CIE Lab (distances there track perceived colour differences), and every cluster
is named by what its colour looks like (lightness, chroma, hue angle), never by its index, so
the result does not depend on the order k-means happens to return its centres in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

GRASS = 'grass'
DIRT_MUD = 'dirt_mud'
PUDDLE = 'puddle'
OTHER = 'other_traversable'
SURFACES = (GRASS, DIRT_MUD, PUDDLE, OTHER)


@dataclass(frozen=True)
class ClusterStats:
    """The mean colour of one cluster in CIE Lab (L 0-100, a and b signed)."""

    lightness: float
    a: float
    b: float
    pixels: int

    @property
    def chroma(self) -> float:
        return math.hypot(self.a, self.b)

    @property
    def hue_deg(self) -> float:
        """Lab hue angle: about 60-100 yellow/brown, 100-180 green, 200-290 blue."""
        return math.degrees(math.atan2(self.b, self.a)) % 360.0


def name_surface(stats: ClusterStats) -> str:
    """The surface a mean colour looks like.

    - green hue with real chroma -> grass;
    - blue-ish, or bright with the faint cool tint of a sky reflection -> puddle;
    - dark with some colour (wet soil), coloured but not green, or brown/yellow -> dirt_mud;
    - neutral grey, dark or bright (asphalt, gravel, concrete) -> other_traversable.
    Bright neutral grey (concrete) and a puddle reflecting an overcast sky look alike; the
    tint decides, so a puddle under a colourless sky may come out as other_traversable.
    """
    chroma, hue, lightness = stats.chroma, stats.hue_deg, stats.lightness
    if chroma >= 16.0 and 100.0 <= hue <= 185.0:
        return GRASS
    if lightness >= 40.0 and chroma >= 6.0 and 195.0 <= hue <= 300.0:
        return PUDDLE
    if lightness >= 58.0 and 5.0 <= chroma < 16.0 and 150.0 <= hue <= 300.0:
        return PUDDLE
    if chroma < 4.0 or (lightness >= 58.0 and chroma < 6.0):
        return OTHER
    if lightness < 58.0 or (chroma >= 8.0 and 20.0 <= hue < 100.0):
        return DIRT_MUD
    return OTHER


def _lab_scale() -> np.ndarray:
    """OpenCV's 8-bit Lab (each channel 0-255) -> L 0-100 and a, b centred on 0, as a
    256x1x3 float32 table: float32(v) * float32(100 / 255) and float32(v) - 128."""
    values = np.arange(256, dtype=np.float32)
    table = np.stack([values * np.float32(100.0 / 255.0), values - 128.0, values - 128.0],
                     axis=1).astype(np.float32)
    return np.ascontiguousarray(table.reshape(256, 1, 3))


_LAB_SCALE = _lab_scale()


def rgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """uint8 RGB (any shape ...x3) -> float32 Lab with L in 0-100 and a, b centred on 0.

    The pixels go to OpenCV as one row: as one column (N x 1) its per-row overhead made
    the conversion of a 320x200 image about 20 times slower. The scaling is a table
    lookup (cv2.LUT): numpy's in-place scaling of the channels took 2.6 ms for 320x200,
    its innermost loop being the two a, b values of a pixel; the table gives the same
    float32 values in a tenth of the time."""
    flat = np.ascontiguousarray(rgb.reshape(1, -1, 3), dtype=np.uint8)
    return cv2.LUT(cv2.cvtColor(flat, cv2.COLOR_RGB2LAB), _LAB_SCALE).reshape(rgb.shape)


def kmeans(points: np.ndarray, clusters: int, seed: int, iterations: int = 20) -> np.ndarray:
    """Lloyd's k-means with k-means++ seeding from a seeded generator; returns the centres.

    Deterministic for a given seed and input order. Fewer distinct colours than clusters give
    fewer centres.
    """
    rng = np.random.default_rng(seed)
    points = np.asarray(points, dtype=np.float32)
    columns = _columns(points)
    k = max(1, min(clusters, len(points)))
    centres = np.empty((k, points.shape[1]), dtype=np.float32)
    centres[0] = points[rng.integers(len(points))]
    nearest = _squared_distance(columns, centres[0])
    for i in range(1, k):
        total = float(nearest.sum())
        if total <= 1e-6:  # fewer distinct colours than clusters
            centres = centres[:i]
            break
        index = int(np.searchsorted(np.cumsum(nearest), rng.random() * total))
        centres[i] = points[min(index, len(points) - 1)]
        np.minimum(nearest, _squared_distance(columns, centres[i]), out=nearest)
    for _ in range(iterations):
        assignment = _nearest_centre(columns, centres)
        counts = np.bincount(assignment, minlength=len(centres)).astype(np.float32)
        filled = counts > 0
        moved = centres.copy()
        for dim, column in enumerate(columns):
            sums = np.bincount(assignment, weights=column, minlength=len(centres))
            moved[filled, dim] = sums[filled] / counts[filled]
        converged = bool(np.abs(moved - centres).max() < 1e-3)
        centres = moved
        if converged:
            break
    return centres


def assign(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Index of the nearest centre for every point (squared Euclidean distance; the first
    centre wins a tie)."""
    return _nearest_centre(_columns(np.asarray(points, dtype=np.float32)),
                           np.asarray(centres, dtype=np.float32))


def _columns(points: np.ndarray) -> np.ndarray:
    """Points as contiguous coordinate columns: each step below is one pass over a column."""
    return np.ascontiguousarray(points.T)


def _squared_distance(columns: np.ndarray, centre: np.ndarray,
                      out: np.ndarray | None = None, scratch: np.ndarray | None = None
                      ) -> np.ndarray:
    """Squared distance of every point to one centre, summed over the coordinates in order
    (so the same float32 values as summing each point's row)."""
    out = np.subtract(columns[0], centre[0], out=out)
    np.multiply(out, out, out=out)
    scratch = np.empty_like(out) if scratch is None else scratch
    for dim in range(1, len(columns)):
        np.subtract(columns[dim], centre[dim], out=scratch)
        np.multiply(scratch, scratch, out=scratch)
        out += scratch
    return out


def _nearest_centre(columns: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """One centre at a time against all points, in buffers made once: with 3 coordinates
    and a few centres this is about twice as fast as a matrix product and an argmin over
    rows, and the earlier centre wins a tie as with argmin."""
    count = columns.shape[1]
    nearest = np.zeros(count, dtype=np.intp)
    best = _squared_distance(columns, centres[0])
    distance = np.empty_like(best)
    scratch = np.empty_like(best)
    closer = np.empty(count, dtype=bool)
    for index in range(1, len(centres)):
        _squared_distance(columns, centres[index], distance, scratch)
        np.less(distance, best, out=closer)
        np.putmask(nearest, closer, index)
        np.minimum(best, distance, out=best)
    return nearest


@dataclass(frozen=True)
class SurfaceSplit:
    """Stage 2's answer: a surface name per traversable pixel, and the clusters behind it."""

    names: np.ndarray  # int index into SURFACES per pixel of the region, -1 outside
    clusters: tuple[tuple[ClusterStats, str], ...]


def split_surfaces(rgb: np.ndarray, region: np.ndarray, clusters: int = 4,
                   sample_pixels: int = 4000, seed: int = 0, *,
                   lab_image: np.ndarray | None = None) -> SurfaceSplit:
    """Cluster the colours of `region` (HxW bool) of `rgb` and name each pixel's surface.

    The centres are fitted on at most `sample_pixels` region pixels drawn with `seed`; every
    region pixel then takes its nearest centre's name. `lab_image` is `rgb_to_lab(rgb)`
    when the caller has it already (the built-in stage 1 computes it).
    """
    names = np.full(region.shape, -1, dtype=np.int8)
    count = int(region.sum())
    if count == 0:
        return SurfaceSplit(names=names, clusters=())
    lab = rgb_to_lab(rgb[region]) if lab_image is None else lab_image[region]
    rng = np.random.default_rng(seed)
    sample = lab if count <= sample_pixels else lab[rng.choice(count, sample_pixels,
                                                               replace=False)]
    centres = kmeans(sample, clusters, seed)
    assignment = assign(lab, centres)
    described: list[tuple[ClusterStats, str]] = []
    cluster_names = np.empty(len(centres), dtype=np.int8)
    members = np.bincount(assignment, minlength=len(centres))
    sums = np.stack([np.bincount(assignment, weights=column, minlength=len(centres))
                     for column in _columns(lab)], axis=1)
    for i in range(len(centres)):
        if members[i] == 0:
            cluster_names[i] = SURFACES.index(OTHER)
            continue
        mean = sums[i] / members[i]
        stats = ClusterStats(float(mean[0]), float(mean[1]), float(mean[2]), int(members[i]))
        name = name_surface(stats)
        cluster_names[i] = SURFACES.index(name)
        described.append((stats, name))
    names[region] = cluster_names[assignment]
    described.sort(key=lambda item: -item[0].pixels)
    return SurfaceSplit(names=names, clusters=tuple(described))
