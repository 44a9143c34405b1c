#!/usr/bin/env python3
"""What one N = 5 COT-SC plan costs on a GPU with the paper's model sizes, without weights.

Builds Qwen2.5-VL-7B- and Llama-3.2-11B-Vision-shaped models from their transformers config
classes (the released checkpoints' layer counts and widths) with random weights, in bf16 on
CUDA, and runs them through the planner's own TransformersBackend: the project's cot-sc
prompt, a 1920x1200 camera frame cut to the pixels the backend sends, N chains in one
batched generate call, every chain forced to exactly --new-tokens tokens. Random weights
cost the same FLOPs as trained ones; only the text is garbage. Prints a table of medians:

- prefill: generate with one new token (image encoder + prompt for the N sequences + 1 step)
- plan: the whole N-chain generate with --new-tokens tokens per chain
- decode: (plan - prefill) / (new tokens - 1), the time of one step for all N chains
- with --frames F (default 4): F frames planned at once, from F threads, which the backend
  (batch_frames F) serves with ONE generate call, their prompts padded into one batch,
  against one call per frame (transformers.batch_frames 1): what batching frames in flight
  gains

    .venv/bin/python bench/bench_gpu_latency.py                   # both models, full size on CUDA
    .venv/bin/python bench/bench_gpu_latency.py --shape smoke     # scaled down (CPU smoke test)

Full size needs a CUDA GPU with about 25 GB free (the two models are built one after the
other); on one H100 the default run takes a few minutes. On a machine without CUDA the
default is --shape smoke: the same code path on models a few layers deep, which checks the
script, not the figures.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import transformers
from transformers import (
    MllamaConfig,
    MllamaProcessor,
    Qwen2_5_VLConfig,
    Qwen2_5_VLProcessor,
    Qwen2VLImageProcessor,
    Qwen2VLVideoProcessor,
)
from transformers.models.mllama.image_processing_pil_mllama import MllamaImageProcessorPil

from offemma_msgs_py.legend import load_legend
from offemma_planner.backends.base import GenerationRequest
from offemma_planner.backends.images import DEFAULT_MAX_PIXELS, fitted_size, to_pil
from offemma_planner.backends.transformers_backend import TransformersBackend
from offemma_planner.core.history import EgoHistory
from offemma_planner.planning.prompts import build_prompt, load_templates

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault('HF_HUB_OFFLINE', '1')
os.environ.setdefault('OFFEMMA_CONFIG_DIR', str(REPO / 'config'))
# The test suite's tokenizer and chat templates: a real BPE tokenizer, trained locally, with
# each family's special tokens (the released tokenizers cannot be downloaded here).
sys.path.insert(0, str(REPO / 'test' / 'planner'))
from tiny_models import (  # noqa: E402
    MLLAMA_CHAT_TEMPLATE,
    MLLAMA_SPECIAL_TOKENS,
    QWEN_CHAT_TEMPLATE,
    QWEN_SPECIAL_TOKENS,
    _fast_tokenizer,
)

CAMERA = (1920, 1200)  # RELLIS-3D's camera (width, height)
FAMILIES = ('qwen2_5_vl', 'mllama')
TITLES = {'qwen2_5_vl': 'Qwen2.5-VL-7B', 'mllama': 'Llama-3.2-11B-Vision'}

# The released checkpoints' shapes (their config.json files), and a scaled-down smoke shape
# that keeps the structure (windowed + full vision attention, mrope; cross-attention layers,
# local + global vision layers, tiles).
QWEN_TEXT = {
    'full': {'vocab_size': 152064, 'hidden_size': 3584, 'intermediate_size': 18944,
             'num_hidden_layers': 28, 'num_attention_heads': 28, 'num_key_value_heads': 4,
             'rms_norm_eps': 1e-6, 'max_position_embeddings': 128000,
             'rope_parameters': {'rope_type': 'default', 'rope_theta': 1000000.0,
                                 'mrope_section': [16, 24, 24]}},
    'smoke': {'vocab_size': 640, 'hidden_size': 64, 'intermediate_size': 128,
              'num_hidden_layers': 2, 'num_attention_heads': 4, 'num_key_value_heads': 2,
              'max_position_embeddings': 4096,
              'rope_parameters': {'rope_type': 'default', 'rope_theta': 1000000.0,
                                  'mrope_section': [2, 3, 3]}},
}
QWEN_VISION = {
    'full': {'depth': 32, 'hidden_size': 1280, 'intermediate_size': 3420, 'num_heads': 16,
             'out_hidden_size': 3584, 'window_size': 112, 'fullatt_block_indexes': [7, 15, 23, 31]},
    'smoke': {'depth': 2, 'hidden_size': 32, 'intermediate_size': 64, 'num_heads': 2,
              'out_hidden_size': 64, 'window_size': 56, 'fullatt_block_indexes': [1]},
}
# Qwen2.5-VL's preprocessor_config.json; the smoke shape keeps images to a few tokens.
QWEN_PIXELS = {'full': {'min_pixels': 3136, 'max_pixels': 12845056},
               'smoke': {'min_pixels': 28 * 28 * 4, 'max_pixels': 28 * 28 * 16}}
MLLAMA_TEXT = {
    'full': {'vocab_size': 128256, 'hidden_size': 4096, 'intermediate_size': 14336,
             'num_hidden_layers': 40, 'num_attention_heads': 32, 'num_key_value_heads': 8,
             'cross_attention_layers': [3, 8, 13, 18, 23, 28, 33, 38],
             'max_position_embeddings': 131072,
             'rope_parameters': {'rope_type': 'llama3', 'rope_theta': 500000.0, 'factor': 8.0,
                                 'low_freq_factor': 1.0, 'high_freq_factor': 4.0,
                                 'original_max_position_embeddings': 8192}},
    'smoke': {'vocab_size': 640, 'hidden_size': 64, 'intermediate_size': 128,
              'num_hidden_layers': 2, 'num_attention_heads': 4, 'num_key_value_heads': 2,
              'cross_attention_layers': [1], 'max_position_embeddings': 4096,
              'rope_parameters': {'rope_type': 'default', 'rope_theta': 500000.0}},
}
MLLAMA_VISION = {
    'full': {'hidden_size': 1280, 'num_hidden_layers': 32, 'num_global_layers': 8,
             'attention_heads': 16, 'intermediate_size': 5120, 'vision_output_dim': 7680,
             'intermediate_layers_indices': [3, 7, 15, 23, 30], 'image_size': 560,
             'patch_size': 14, 'max_num_tiles': 4},
    'smoke': {'hidden_size': 32, 'num_hidden_layers': 2, 'num_global_layers': 1,
              'attention_heads': 2, 'intermediate_size': 64, 'vision_output_dim': 64,
              'intermediate_layers_indices': [0], 'image_size': 56, 'patch_size': 14,
              'max_num_tiles': 2},
}


def write_qwen(directory: Path, shape: str) -> None:
    """config.json and the processor files of a Qwen2.5-VL of this shape (no weights)."""
    tokenizer, ids = _fast_tokenizer(QWEN_SPECIAL_TOKENS, eos_token='<|im_end|>',
                                     pad_token='<|endoftext|>')
    pixels = QWEN_PIXELS[shape]
    Qwen2_5_VLProcessor(image_processor=Qwen2VLImageProcessor(**pixels),
                        video_processor=Qwen2VLVideoProcessor(**pixels), tokenizer=tokenizer,
                        chat_template=QWEN_CHAT_TEMPLATE).save_pretrained(directory)
    text = {**QWEN_TEXT[shape], 'bos_token_id': ids['<|endoftext|>'],
            'eos_token_id': ids['<|im_end|>'], 'pad_token_id': ids['<|endoftext|>']}
    vision = {**QWEN_VISION[shape], 'patch_size': 14, 'spatial_merge_size': 2,
              'temporal_patch_size': 2}
    Qwen2_5_VLConfig(text_config=text, vision_config=vision,
                     image_token_id=ids['<|image_pad|>'], video_token_id=ids['<|video_pad|>'],
                     vision_start_token_id=ids['<|vision_start|>'],
                     vision_end_token_id=ids['<|vision_end|>']).save_pretrained(directory)


def write_mllama(directory: Path, shape: str) -> None:
    """config.json and the processor files of a Llama-3.2-Vision of this shape (no weights)."""
    tokenizer, ids = _fast_tokenizer(MLLAMA_SPECIAL_TOKENS, bos_token='<|begin_of_text|>',
                                     eos_token='<|eot_id|>',
                                     pad_token='<|finetune_right_pad_id|>')
    vision = MLLAMA_VISION[shape]
    side = vision['image_size']
    image_processor = MllamaImageProcessorPil(size={'height': side, 'width': side},
                                              max_image_tiles=vision['max_num_tiles'])
    MllamaProcessor(image_processor=image_processor, tokenizer=tokenizer,
                    chat_template=MLLAMA_CHAT_TEMPLATE).save_pretrained(directory)
    text = {**MLLAMA_TEXT[shape], 'bos_token_id': ids['<|begin_of_text|>'],
            'eos_token_id': [ids['<|eot_id|>'], ids['<|end_of_text|>']],
            'pad_token_id': ids['<|finetune_right_pad_id|>']}
    aspect_ratios = [[1, 1], [1, 2], [1, 3], [1, 4], [2, 1], [2, 2], [3, 1], [4, 1]]
    vision = {**vision, 'supported_aspect_ratios': [
        ratio for ratio in aspect_ratios if ratio[0] * ratio[1] <= vision['max_num_tiles']]}
    MllamaConfig(text_config=text, vision_config=vision,
                 image_token_index=ids['<|image|>']).save_pretrained(directory)


class RandomWeightsBackend(TransformersBackend):
    """The planner's TransformersBackend with the model built from config.json with random
    weights, straight on the device, instead of loaded (there are no weights to load)."""

    def _load_model(self, transformers_module: Any, source: str, trust_remote_code: bool) -> Any:
        config = transformers_module.AutoConfig.from_pretrained(source)
        device = 'cuda' if self.device_map == 'auto' else self.device_map
        with torch.device(device):
            model = transformers_module.AutoModelForImageTextToText.from_config(
                config, dtype=self.torch_dtype, attn_implementation=self.attn_implementation)
        self.device_map = device
        return model


@dataclass
class Figures:
    """One model's row."""

    family: str
    params_b: float
    image_sent: tuple[int, int]
    prompt_tokens: int
    build_s: float
    prefill_ms: list[float]
    plan_ms: list[float]
    batched_ms: list[float]  # --frames frames' chains in one generate call
    peak_gib: float

    def medians(self, new_tokens: int) -> tuple[float, float, float]:
        prefill, plan = statistics.median(self.prefill_ms), statistics.median(self.plan_ms)
        return prefill, plan, (plan - prefill) / max(1, new_tokens - 1)


def make_request(samples: int, new_tokens: int, seed: int) -> GenerationRequest:
    """The project's cot-sc prompt for a frame with 3 s of history, and a camera-sized frame."""
    history = EgoHistory(times=(-2.0, -1.0, 0.0), speeds=(2.0, 2.2, 2.4),
                         curvatures=(0.0, 0.01, 0.0), complete=True)
    prompt = build_prompt('cot-sc', history, 5, 1.0, load_legend('legend.yaml'),
                          load_templates(), image_mode='overlay')
    image = np.random.default_rng(seed).integers(0, 256, size=(CAMERA[1], CAMERA[0], 3),
                                                 dtype=np.uint8)
    return GenerationRequest(system_prompt=prompt.system, user_prompt=prompt.user,
                             images=(image,), samples=samples, history=history, stamp=0.0,
                             prompt_hash=prompt.hash, max_new_tokens=new_tokens,
                             temperature=0.7, top_p=0.9, seed=seed)


def prompt_tokens(backend: TransformersBackend, request: GenerationRequest) -> int:
    """How many tokens the model's prompt holds (image tokens included where inline)."""
    text = backend.processor.apply_chat_template(backend.messages(request),
                                                 add_generation_prompt=True, tokenize=False)
    images = [to_pil(image, backend.max_image_pixels) for image in request.images]
    inputs = backend.processor(text=[text], images=images, return_tensors='pt',
                               add_special_tokens=False)
    return int(inputs['input_ids'].shape[1])


def frames_in_one_call(backend: TransformersBackend, requests: list[GenerationRequest]) -> None:
    """The requests from one thread each, at once: frames in flight. The backend's batcher
    gathers them (its window is open until all are in) into one generate call."""
    backend.hf_model.generation_config.min_new_tokens = max(r.max_new_tokens for r in requests)
    before = backend.batcher.batched_items
    backend.batcher.window_s = 60.0  # the first frame waits for the others, not longer
    try:
        with ThreadPoolExecutor(max_workers=len(requests)) as pool:
            replies = list(pool.map(backend.generate, requests))
    finally:
        backend.batcher.window_s = 0.0
    assert [len(texts) for texts in replies] == [r.samples for r in requests]
    assert backend.batcher.batched_items == before + len(requests), 'not one call for all'


def timed_ms(function: Any, cuda: bool) -> float:
    if cuda:
        torch.cuda.synchronize()
    start = time.perf_counter()
    function()
    if cuda:
        torch.cuda.synchronize()
    return (time.perf_counter() - start) * 1e3


def measure(family: str, shape: str, args: argparse.Namespace, scratch: Path) -> Figures:
    cuda = torch.cuda.is_available()
    directory = scratch / f'{family}-{shape}'
    directory.mkdir()
    (write_qwen if family == 'qwen2_5_vl' else write_mllama)(directory, shape)
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    start = time.perf_counter()
    # batch_frames F: frames arriving together share a call; one alone is the unbatched call
    backend = RandomWeightsBackend(str(directory), dtype=args.dtype, batch_frames=args.frames,
                                   batch_window_ms=0.0)
    build_s = time.perf_counter() - start
    try:
        model = backend.hf_model
        params_b = sum(p.numel() for p in model.parameters()) / 1e9
        generation = model.generation_config
        plan = make_request(args.samples, args.new_tokens, 0)
        prefill = make_request(args.samples, 1, 0)

        def run(request: GenerationRequest) -> None:
            generation.min_new_tokens = request.max_new_tokens  # every chain exactly as long
            texts = backend.generate(request)
            assert len(texts) == request.samples

        for _ in range(args.warmups):
            run(prefill)
            run(plan)
        prefill_ms, plan_ms = [], []
        for _ in range(args.repeats):
            prefill_ms.append(timed_ms(lambda: run(prefill), cuda))
            plan_ms.append(timed_ms(lambda: run(plan), cuda))
        frames = [make_request(args.samples, args.new_tokens, seed) for seed in range(args.frames)]
        batched_ms = []
        if args.frames > 1:
            for _ in range(args.warmups):
                frames_in_one_call(backend, frames)
            batched_ms = [timed_ms(lambda: frames_in_one_call(backend, frames), cuda)
                          for _ in range(args.repeats)]
        sent = fitted_size(*CAMERA, backend.max_image_pixels)
        tokens = prompt_tokens(backend, plan)
        peak = torch.cuda.max_memory_allocated() / 2**30 if cuda else 0.0
    finally:
        backend.close()
        gc.collect()
    return Figures(family, params_b, sent, tokens, build_s, prefill_ms, plan_ms, batched_ms,
                   peak)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split('\n\n')[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='\n\n'.join(__doc__.split('\n\n')[1:]))
    parser.add_argument('--model', choices=(*FAMILIES, 'both'), default='both')
    parser.add_argument('--shape', choices=('full', 'smoke'), default='',
                        help='model size (default: full on CUDA, smoke without)')
    parser.add_argument('--samples', type=int, default=5, help="COT-SC's N (5)")
    parser.add_argument('--new-tokens', type=int, default=256,
                        help='tokens generated per chain, every chain exactly this many (256)')
    parser.add_argument('--repeats', type=int, default=3, help='timed runs after a warm-up (3)')
    parser.add_argument('--frames', type=int, default=4,
                        help='also time this many frames in one generate call (4; 1: not)')
    parser.add_argument('--warmups', type=int, default=1, help='untimed runs of each first (1)')
    parser.add_argument('--dtype', default='', help='default: bfloat16 on CUDA, float32 on CPU')
    parser.add_argument('--json', default='', help='also write the figures to this file')
    args = parser.parse_args(argv)
    cuda = torch.cuda.is_available()
    shape = args.shape or ('full' if cuda else 'smoke')
    if shape == 'full' and not cuda:
        parser.error('--shape full needs a CUDA GPU (about 17 GB for the 7B model and 22 GB '
                     'for the 11B in bf16); use --shape smoke here')
    if min(args.samples, args.repeats, args.frames) < 1 or args.new_tokens < 2 \
            or args.warmups < 0:
        parser.error('--samples, --repeats and --frames must be >= 1, --new-tokens >= 2, '
                     '--warmups >= 0')
    args.dtype = args.dtype or ('bfloat16' if cuda else 'float32')
    families = FAMILIES if args.model == 'both' else (args.model,)
    transformers.logging.set_verbosity_error()  # random weights: no "not initialised" noise

    with tempfile.TemporaryDirectory() as scratch:
        rows = [measure(family, shape, args, Path(scratch)) for family in families]

    device = torch.cuda.get_device_name(0) if cuda else f'CPU ({os.cpu_count()} cores)'
    print(f'\nN = {args.samples} chains x {args.new_tokens} new tokens, {shape} shape, '
          f'{args.dtype}, {device}, random weights, medians of {args.repeats} runs; camera '
          f'{CAMERA[0]}x{CAMERA[1]} cut to at most {DEFAULT_MAX_PIXELS} pixels by the backend\n')
    print('| model | params (B) | image sent | prompt tokens | prefill ms | decode ms/step '
          '| plan ms | chain tokens/s | peak GiB | build s |')
    print('| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |')
    for row in rows:
        prefill, plan, step = row.medians(args.new_tokens)
        # a plan timed below its prefill (noise on a loaded CPU) has no decode figure
        decode, rate = ((f'{step:.2f}', f'{args.samples / step * 1e3:.0f}') if step > 0
                        else ('-', '-'))
        title = TITLES[row.family] + ('' if shape == 'full' else ' (smoke)')
        print(f'| {title} | {row.params_b:.2f} | {row.image_sent[0]}x{row.image_sent[1]} '
              f'| {row.prompt_tokens} | {prefill:.1f} | {decode} | {plan:.1f} | {rate} '
              f'| {row.peak_gib:.1f} | {row.build_s:.1f} |')
    if args.frames > 1:
        print(f'\n{args.frames} frames x N = {args.samples} chains: one generate call per frame '
              '(transformers.batch_frames 1, the default) against the frames planned at once '
              f'in one call (batch_frames {args.frames})\n')
        print('| model | one call per frame, ms | one call for all, ms | gain |')
        print('| --- | ---: | ---: | ---: |')
        for row in rows:
            serial = args.frames * row.medians(args.new_tokens)[1]
            batched = statistics.median(row.batched_ms)
            print(f'| {TITLES[row.family]} | {serial:.1f} | {batched:.1f} | '
                  f'{serial / batched:.2f}x |')
    if args.json:
        Path(args.json).write_text(json.dumps({
            'shape': shape, 'samples': args.samples, 'new_tokens': args.new_tokens,
            'dtype': args.dtype, 'device': device, 'machine': platform.platform(),
            'rows': [row.__dict__ for row in rows]}, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
