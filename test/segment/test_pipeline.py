"""The VP-Block pipeline on synthetic scenes: right labels per region, names not by index."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offemma_msgs_py.legend import load_legend
from offemma_segment.class_map import UNKNOWN, load_class_map
from offemma_segment.pipeline import PipelineConfig, SegmentationResult, VisualPromptPipeline
from offemma_segment.stage1 import BUILTIN_NAME
from offemma_segment.stage2 import (
    DIRT_MUD,
    GRASS,
    OTHER,
    PUDDLE,
    SURFACES,
    ClusterStats,
    kmeans,
    name_surface,
    rgb_to_lab,
    split_surfaces,
)

from .conftest import BOX_RGB, GRASS_RGB, PUDDLE_RGB, SKY_RGB, TRACK_RGB, Scene, make_scene


@pytest.fixture(scope='module')
def pipeline() -> VisualPromptPipeline:
    return VisualPromptPipeline()


@pytest.fixture(scope='module')
def result(pipeline: VisualPromptPipeline, scene: Scene) -> SegmentationResult:
    return pipeline.segment(scene.rgb)


def label_share(pipeline: VisualPromptPipeline, labels: np.ndarray, region: np.ndarray,
                name: str) -> float:
    return float((labels[region] == pipeline.legend.by_name(name).id).mean())


@pytest.mark.parametrize('name', ['sky', 'grass', 'dirt_mud', 'puddle', 'obstacle',
                                  'non_traversable'])
def test_each_region_gets_its_label(pipeline: VisualPromptPipeline, scene: Scene,
                                    result: SegmentationResult, name: str) -> None:
    region = scene.regions[name]
    assert region.sum() > 500
    assert label_share(pipeline, result.labels, region, name) > 0.95


def test_outputs_shapes_colours_and_metadata(pipeline: VisualPromptPipeline, scene: Scene,
                                             result: SegmentationResult) -> None:
    height, width = scene.rgb.shape[:2]
    assert result.labels.shape == (height, width) and result.labels.dtype == np.uint8
    assert result.mask.shape == (height, width, 3) and result.mask.dtype == np.uint8
    assert result.overlay.shape == (height, width, 3)
    legend = load_legend('legend.yaml')
    # the mask is exactly the legend palette applied to the label ids
    assert np.array_equal(result.mask, legend.colorize(result.labels))
    # the overlay mixes camera and mask, and names were drawn (white text pixels)
    assert not np.array_equal(result.overlay, result.mask)
    blend = (0.5 * scene.rgb.astype(np.float32) + 0.5 * result.mask).round()
    drawn = np.abs(result.overlay.astype(np.float32) - blend).max(axis=2) > 2
    assert 200 < drawn.sum() < 0.2 * drawn.size
    assert result.stage1_name == BUILTIN_NAME == 'builtin heuristic (no trained weights)'
    assert set(result.timings_ms) >= {'stage1', 'stage2', 'render', 'total'}
    assert all(v >= 0 for v in result.timings_ms.values())


def test_stage2_off_leaves_traversable_unsplit(scene: Scene) -> None:
    pipeline = VisualPromptPipeline(PipelineConfig(stage2_enabled=False))
    labels = pipeline.segment(scene.rgb).labels
    for name in ('grass', 'dirt_mud', 'puddle'):
        assert label_share(pipeline, labels, scene.regions[name], OTHER) > 0.95


def test_non_contiguous_input(pipeline: VisualPromptPipeline, scene: Scene,
                              result: SegmentationResult) -> None:
    bgr = np.ascontiguousarray(scene.rgb[:, :, ::-1])
    assert np.array_equal(pipeline.segment(bgr[:, :, ::-1]).labels, result.labels)


def test_deterministic_for_a_seed(pipeline: VisualPromptPipeline, scene: Scene,
                                  result: SegmentationResult) -> None:
    assert np.array_equal(pipeline.segment(scene.rgb).labels, result.labels)


def test_names_do_not_depend_on_cluster_order(scene: Scene) -> None:
    """Different seeds order the centres differently; shuffled pixels too: names stay."""
    ground = scene.regions['grass'] | scene.regions['dirt_mud'] | scene.regions['puddle']
    lab = rgb_to_lab(scene.rgb[ground])
    orders = {tuple(np.argsort(kmeans(lab[::7], 4, seed)[:, 0])) for seed in range(8)}
    assert len(orders) > 1, 'the seeds should give the centres in different orders'

    reference = split_surfaces(scene.rgb, ground, seed=0).names
    for seed in range(1, 6):
        assert np.array_equal(split_surfaces(scene.rgb, ground, seed=seed).names, reference)
    # shuffle the pixels of the image (a permutation), segment, undo the permutation
    rng = np.random.default_rng(3)
    flat = scene.rgb.reshape(-1, 3)
    perm = rng.permutation(len(flat))
    shuffled = flat[perm].reshape(scene.rgb.shape)
    names = split_surfaces(shuffled, ground.reshape(-1)[perm].reshape(ground.shape),
                           seed=11).names.reshape(-1)
    restored = np.empty_like(names)
    restored[perm] = names
    assert np.array_equal(restored.reshape(ground.shape), reference)
    for name in (GRASS, DIRT_MUD, PUDDLE):
        region = scene.regions[name]
        assert (reference[region] == SURFACES.index(name)).mean() > 0.95


def test_kmeans_finds_fewer_centres_for_fewer_colours() -> None:
    points = np.repeat(np.array([[10.0, 0.0, 0.0], [60.0, 5.0, 5.0]], dtype=np.float32), 50,
                       axis=0)
    centres = kmeans(points, 4, seed=0)
    assert len(centres) == 2
    assert sorted(centres[:, 0].round().tolist()) == [10.0, 60.0]


def _stats(rgb: tuple[int, int, int]) -> ClusterStats:
    lab = rgb_to_lab(np.array([[rgb]], dtype=np.uint8))[0, 0]
    return ClusterStats(float(lab[0]), float(lab[1]), float(lab[2]), 1)


@pytest.mark.parametrize(('rgb', 'name'), [
    (GRASS_RGB, GRASS), ((40, 110, 30), GRASS), ((95, 140, 40), GRASS),
    (TRACK_RGB, DIRT_MUD), ((90, 70, 50), DIRT_MUD), ((60, 55, 50), DIRT_MUD),
    ((160, 120, 80), DIRT_MUD),
    (PUDDLE_RGB, PUDDLE), ((180, 205, 215), PUDDLE), ((110, 140, 170), PUDDLE),
    ((128, 128, 128), OTHER), ((170, 170, 172), OTHER), ((85, 85, 88), OTHER),
])
def test_surface_names_follow_colour(rgb: tuple[int, int, int], name: str) -> None:
    assert name_surface(_stats(rgb)) == name


def test_empty_region_and_bad_input(pipeline: VisualPromptPipeline) -> None:
    blank = np.zeros((20, 30, 3), dtype=np.uint8)
    split = split_surfaces(blank, np.zeros((20, 30), dtype=bool))
    assert (split.names == -1).all() and split.clusters == ()
    assert pipeline.segment(blank).labels.shape == (20, 30)  # tiny images work
    for bad in (np.zeros((0, 10, 3), np.uint8), np.zeros((10, 10), np.uint8),
                np.zeros((10, 10, 3), np.float32)):
        with pytest.raises(ValueError, match='HxWx3 uint8'):
            pipeline.segment(bad)


def test_params_are_read_and_checked() -> None:
    config = PipelineConfig.from_params({'stage2.clusters': 3, 'work_width': 200,
                                         'image_topic': '/x', 'stage2.enabled': False})
    assert config.stage2_clusters == 3 and config.work_width == 200
    assert config.stage2_enabled is False
    with pytest.raises(ValueError, match=r'stage1\.backend'):
        PipelineConfig.from_params({'stage1.backend': 'magic'})
    with pytest.raises(ValueError, match=r'stage2\.enabled'):
        PipelineConfig.from_params({'stage2.enabled': 'yes'})
    with pytest.raises(ValueError, match=r'stage2\.clusters'):
        PipelineConfig.from_params({'stage2.clusters': 0})


def test_from_params_file_defaults(scene: Scene) -> None:
    from offemma_msgs_py.config import load_node_params

    params = load_node_params('segment_node')
    pipeline = VisualPromptPipeline.from_params(params)
    assert pipeline.config.stage1_backend == params['stage1.backend']
    assert pipeline.segment(scene.rgb).labels.shape == scene.rgb.shape[:2]


def test_class_map_pools_rellis_ids() -> None:
    class_map = load_class_map('rellis_to_groups.yaml')
    ids = np.array([[0, 7, 3, 33], [4, 17, 31, 19]], dtype=np.uint8)
    assert class_map.groups(ids).tolist() == [[UNKNOWN, 0, 1, 1], [2, 3, 1, 2]]
    assert class_map.surface_of[31] == PUDDLE and class_map.surface_of[33] == DIRT_MUD


def test_class_map_errors_name_the_problem(tmp_path) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text('groups:\n  sky: [7]\n  traversable: [7]\n')
    with pytest.raises(ValueError, match='both'):
        load_class_map(bad)
    bad.write_text('groups:\n  water: [6]\n')
    with pytest.raises(ValueError, match='unknown group'):
        load_class_map(bad)


def test_other_scene_sizes_still_right() -> None:
    """A wide 1920x1200 scene goes through the same path (downscale, upsample)."""
    big = make_scene(width=1920, height=1200, seed=5)
    pipeline = VisualPromptPipeline()
    labels = pipeline.segment(big.rgb).labels
    assert labels.shape == (1200, 1920)
    for name in ('sky', 'grass', 'dirt_mud', 'puddle', 'obstacle'):
        assert label_share(pipeline, labels, big.regions[name], name) > 0.9, name


def test_colours_of_the_fixture_are_what_the_tests_say() -> None:
    """Guard: the scene's colour constants are distinct (a typo would hide a wrong rule)."""
    assert len({SKY_RGB, GRASS_RGB, TRACK_RGB, PUDDLE_RGB, BOX_RGB}) == 5


@settings(max_examples=40, deadline=None)
@given(height=st.integers(1, 90), width=st.integers(1, 400), seed=st.integers(0, 2**16),
       flat=st.booleans())
def test_any_image_gives_valid_outputs(pipeline: VisualPromptPipeline, height: int, width: int,
                                       seed: int, flat: bool) -> None:
    rng = np.random.default_rng(seed)
    if flat:
        rgb = np.full((height, width, 3), rng.integers(0, 256, 3), dtype=np.uint8)
    else:
        rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    result = pipeline.segment(rgb)
    assert result.labels.shape == (height, width)
    assert result.overlay.shape == result.mask.shape == (height, width, 3)
    known = {label.id for label in pipeline.legend.labels}
    assert set(np.unique(result.labels).tolist()) <= known


def test_overcast_sky_and_concrete_road(pipeline: VisualPromptPipeline) -> None:
    """A grey sky is still sky; a bright neutral road is other_traversable, not a puddle."""
    import cv2

    height, width, horizon = 300, 480, 110
    rows, cols = np.arange(height)[:, None], np.arange(width)[None, :]
    sky = np.broadcast_to(rows < horizon, (height, width))
    road = ~sky & (np.abs(cols - width / 2) < 0.04 * width + (rows - horizon) * 0.45 * width
                   / height)
    rgb = np.zeros((height, width, 3), dtype=np.float32)
    rgb[sky] = (205, 208, 212)
    rgb[~sky] = (70, 150, 40)
    rgb[road] = (165, 165, 168)
    rgb += np.random.default_rng(1).normal(0.0, 5.0, rgb.shape)
    labels = pipeline.segment(np.clip(rgb, 0, 255).astype(np.uint8)).labels

    def core(mask: np.ndarray) -> np.ndarray:
        return cv2.erode(mask.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)

    assert label_share(pipeline, labels, core(road), OTHER) > 0.95
    assert label_share(pipeline, labels, core(sky), 'sky') > 0.95
    assert label_share(pipeline, labels, core(~sky & ~road), GRASS) > 0.95
