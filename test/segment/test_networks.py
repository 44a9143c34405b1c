"""Network stage 1: SegFormer and TorchScript from local files, and the training command."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from offemma_segment.pipeline import PipelineConfig, VisualPromptPipeline
from offemma_segment.stage1 import Stage1Error
from offemma_segment.train import main as train_main
from offemma_segment.train import read_split

from .conftest import make_scene

pytestmark = pytest.mark.slow


def tiny_segformer(directory: Path, num_labels: int = 4) -> Path:
    """A random tiny SegFormer with its image processor, saved as a checkpoint directory."""
    from transformers import (
        SegformerConfig,
        SegformerForSemanticSegmentation,
        SegformerImageProcessor,
    )

    torch.manual_seed(0)
    config = SegformerConfig(depths=[1, 1, 1, 1], hidden_sizes=[8, 16, 24, 32],
                             num_attention_heads=[1, 1, 1, 1], decoder_hidden_size=16,
                             num_labels=num_labels)
    SegformerForSemanticSegmentation(config).save_pretrained(directory)
    SegformerImageProcessor(size={'height': 64, 'width': 96}).save_pretrained(directory)
    return directory


def test_segformer_checkpoint_loads_through_the_config(tmp_path: Path) -> None:
    weights = tiny_segformer(tmp_path / 'segformer')
    pipeline = VisualPromptPipeline.from_params({
        'stage1.backend': 'segformer', 'stage1.weights': str(weights),
        'stage1.class_map': 'groups', 'stage1.device': 'cpu'})
    assert pipeline.stage1_name.startswith('segformer segformer')
    assert 'no trained weights' not in pipeline.stage1_name
    scene = make_scene(160, 100)
    result = pipeline.segment(scene.rgb)
    assert result.labels.shape == (100, 160)
    assert result.groups is not None and result.groups.max() < 4  # every pixel has a group
    legend = pipeline.legend
    assert np.array_equal(result.mask, legend.colorize(result.labels))


def test_segformer_with_rellis_ids_uses_the_class_map(tmp_path: Path) -> None:
    """A 35-class network (RELLIS raw ids) pooled by rellis_to_groups.yaml: ids 0, 2, ...
    that are unmapped come out as unknown, never as a wrong group."""
    weights = tiny_segformer(tmp_path / 'rellis', num_labels=35)
    pipeline = VisualPromptPipeline(PipelineConfig(
        stage1_backend='segformer', stage1_weights=str(weights)))
    groups = pipeline.stage1.segment(make_scene(96, 64).rgb, (96, 64))
    assert set(np.unique(groups).tolist()) <= {0, 1, 2, 3, 255}


class Halves(torch.nn.Module):
    """Top quarter RELLIS sky (7), the rest RELLIS grass (3); returns a dict like torchvision."""

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        n, _, h, w = x.shape
        logits = torch.zeros(n, 35, h // 4, w // 4)
        logits[:, 7, : h // 16] = 1.0
        logits[:, 3, h // 16:] = 1.0
        return {'out': logits}


class Plain(torch.nn.Module):
    """Every pixel the fourth group (obstacle), as a bare tensor."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits = torch.zeros(x.shape[0], 4, x.shape[2], x.shape[3])
        logits[:, 3] = 1.0
        return logits


def test_torchscript_module_loads_and_maps_classes(tmp_path: Path) -> None:
    path = tmp_path / 'halves.pt'
    torch.jit.script(Halves()).save(str(path))
    pipeline = VisualPromptPipeline(PipelineConfig(
        stage1_backend='torchscript', stage1_weights=str(path), stage1_input_width=128,
        stage1_input_height=96))
    assert pipeline.stage1_name.startswith('torchscript halves.pt')
    scene = make_scene(160, 100)
    labels = pipeline.segment(scene.rgb).labels
    legend = pipeline.legend
    assert (labels[:20] == legend.by_name('sky').id).all()
    # the lower part is traversable: stage 2 names it by colour (the green grass is grass)
    assert (labels[60:, :20] == legend.by_name('grass').id).mean() > 0.9
    assert (labels[40:] != legend.by_name('sky').id).all()

    plain = tmp_path / 'plain.pt'
    torch.jit.script(Plain()).save(str(plain))
    pipeline = VisualPromptPipeline(PipelineConfig(
        stage1_backend='torchscript', stage1_weights=str(plain), stage1_class_map='groups',
        stage1_input_width=64, stage1_input_height=64))
    assert (pipeline.segment(scene.rgb).labels == legend.by_name('obstacle').id).all()


def test_missing_or_broken_weights_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(Stage1Error, match='no such checkpoint directory'):
        VisualPromptPipeline(PipelineConfig(stage1_backend='segformer',
                                            stage1_weights=str(tmp_path / 'nope')))
    with pytest.raises(Stage1Error, match='no such TorchScript file'):
        VisualPromptPipeline(PipelineConfig(stage1_backend='torchscript', stage1_weights=''))
    junk = tmp_path / 'junk.pt'
    junk.write_bytes(b'not a module')
    with pytest.raises(Stage1Error, match='not a TorchScript module'):
        VisualPromptPipeline(PipelineConfig(stage1_backend='torchscript',
                                            stage1_weights=str(junk)))
    empty_dir = tmp_path / 'empty'
    empty_dir.mkdir()
    with pytest.raises(Stage1Error, match='cannot load'):
        VisualPromptPipeline(PipelineConfig(stage1_backend='segformer',
                                            stage1_weights=str(empty_dir)))
    with pytest.raises(Stage1Error, match='class_map'):
        VisualPromptPipeline(PipelineConfig(stage1_backend='torchscript',
                                            stage1_weights=str(junk),
                                            stage1_class_map='missing_map.yaml'))


@pytest.mark.skipif(torch.cuda.is_available(), reason='checks the CPU-only error')
def test_cuda_without_cuda_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / 'plain.pt'
    torch.jit.script(Plain()).save(str(path))
    with pytest.raises(Stage1Error, match='CUDA'):
        VisualPromptPipeline(PipelineConfig(stage1_backend='torchscript',
                                            stage1_weights=str(path), stage1_device='cuda'))


def write_dataset(root: Path, count: int, seed: int) -> list[str]:
    """Images and raw-id labels in the RELLIS-3D folder layout; returns the split lines."""
    (root / 'pylon_camera_node').mkdir(parents=True, exist_ok=True)
    (root / 'pylon_camera_node_label_id').mkdir(parents=True, exist_ok=True)
    lines = []
    for i in range(count):
        scene = make_scene(64, 64, seed=seed + i)
        stem = f'frame{seed + i:06d}-1581624652_{i:03d}'
        image = f'pylon_camera_node/{stem}.jpg'
        label = f'pylon_camera_node_label_id/{stem}.png'
        cv2.imwrite(str(root / image), cv2.cvtColor(scene.rgb, cv2.COLOR_RGB2BGR))
        rellis = scene.rellis.copy()
        rellis[:2] = 0  # some void pixels: ignored
        cv2.imwrite(str(root / label), rellis)
        lines.append(f'{image} {label}')
    return lines


def test_training_command_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                     ) -> None:
    root = tmp_path / 'rellis'
    (tmp_path / 'train.lst').write_text('\n'.join(write_dataset(root, 6, 0)) + '\n')
    (tmp_path / 'val.lst').write_text('# validation\n' + '\n'.join(write_dataset(root, 2, 50)))
    out = tmp_path / 'checkpoint'
    code = train_main(['--train-list', str(tmp_path / 'train.lst'),
                       '--val-list', str(tmp_path / 'val.lst'), '--data-root', str(root),
                       '--out', str(out), '--arch', 'tiny', '--size', '64', '64',
                       '--epochs', '4', '--batch-size', '2', '--lr', '0.005'])
    printed = capsys.readouterr().out
    assert code == 0
    report = json.loads((out / 'training_report.json').read_text())
    losses = report['epoch_losses']
    assert len(losses) == 4 and losses[-1] < losses[0]
    assert set(report['val_iou']) == {'sky', 'traversable', 'non_traversable', 'obstacle'}
    # it learned something real: the sky (the largest, simplest group) is found on held-out
    # images (measured 0.89 after 4 epochs)
    assert report['val_iou']['sky'] > 0.5
    assert 'validation IoU: sky' in printed
    # the checkpoint loads into stage 1 and labels a frame
    pipeline = VisualPromptPipeline(PipelineConfig(
        stage1_backend='segformer', stage1_weights=str(out), stage1_class_map='groups'))
    result = pipeline.segment(make_scene(128, 128, seed=99).rgb)
    assert result.labels.shape == (128, 128)
    assert result.groups is not None and set(np.unique(result.groups)) <= {0, 1, 2, 3}


def test_training_rejects_bad_lists(tmp_path: Path) -> None:
    bad = tmp_path / 'bad.lst'
    bad.write_text('only_one_path.jpg\n')
    with pytest.raises(ValueError, match=r'bad\.lst:1'):
        read_split(bad)
    bad.write_text('a.jpg b.png\n')
    with pytest.raises(ValueError, match='no such file'):
        read_split(bad)
    script = Path(sys.executable).with_name('offemma-train-segformer')
    proc = subprocess.run([str(script), '--train-list', str(bad), '--val-list', str(bad),
                           '--out', str(tmp_path / 'o'), '--arch', 'tiny'],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 1 and 'no such file' in proc.stderr


def test_training_from_a_local_checkpoint(tmp_path: Path) -> None:
    """--init: a checkpoint with another head (35 RELLIS classes) gets a four-group head."""
    root = tmp_path / 'rellis'
    lines = write_dataset(root, 2, 7)
    (tmp_path / 'all.lst').write_text('\n'.join(lines) + '\n')
    init = tiny_segformer(tmp_path / 'init', num_labels=35)
    out = tmp_path / 'finetuned'
    code = train_main(['--train-list', str(tmp_path / 'all.lst'),
                       '--val-list', str(tmp_path / 'all.lst'), '--data-root', str(root),
                       '--out', str(out), '--init', str(init), '--size', '64', '64',
                       '--epochs', '1', '--batch-size', '2', '--lr', '0.001'])
    assert code == 0
    config = json.loads((out / 'config.json').read_text())
    assert len(config['id2label']) == 4
    assert set(config['id2label'].values()) == {'sky', 'traversable', 'non_traversable',
                                                'obstacle'}
    report = json.loads((out / 'training_report.json').read_text())
    assert report['source'] == f'checkpoint {init}'


def test_training_rejects_a_colour_label(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """RELLIS ships colour label PNGs too; the raw-id ones are needed, and the error says so."""
    image, label = tmp_path / 'a.jpg', tmp_path / 'a_color.png'
    cv2.imwrite(str(image), make_scene(64, 64).rgb)
    cv2.imwrite(str(label), make_scene(64, 64).rgb)
    (tmp_path / 'x.lst').write_text('a.jpg a_color.png\n')
    code = train_main(['--train-list', str(tmp_path / 'x.lst'), '--val-list',
                       str(tmp_path / 'x.lst'), '--out', str(tmp_path / 'o'), '--arch', 'tiny'])
    assert code == 1
    assert 'a_color.png: not a single-channel 8-bit label image' in capsys.readouterr().err
