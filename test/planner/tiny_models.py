"""Tiny random-weight VLM checkpoints, built inside the test suite.

No weights can be downloaded here, so the tests make their own: the real model classes
(Qwen2.5-VL, Mllama / Llama-3.2-Vision) with a handful of layers, a BPE tokenizer trained on a
paragraph with the special tokens each family needs, the family's processor and a chat
template in the family's format. Each is written with save_pretrained, so it loads through
AutoProcessor / AutoModelForImageTextToText exactly as a real checkpoint directory does. The
replies are garbage, which is what the planner's failure path needs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

# A paragraph to train the tokenizer on: the words, digits and punctuation of the task.
TRAINING_TEXT = """
The vehicle drives along a dirt trail in an off-road scene. Grass lies on both sides, trees
and bushes stand further away, a puddle of water and some mud cover part of the path ahead.
The sky is blue. A person walks near the fence, another vehicle is parked next to a log.
Step 1, scene: describe the terrain, the traversable region and the obstacles in the image.
Step 2, objects: list the critical objects, their position (left, right, ahead) and distance.
Step 3, intent: say whether the ego vehicle should keep going, slow down, stop or turn.
Step 4, motion: give the speed in metres per second and the curvature in inverse metres for
each of the next five seconds as a list [(v1, c1), (v2, c2), (v3, c3), (v4, c4), (v5, c5)].
History: speed 2.5 m/s, curvature 0.01 1/m; speed 3.1 m/s, curvature -0.02 1/m; speed 0.0.
Answer: [(2.4, 0.00), (2.6, 0.01), (2.8, 0.02), (3.0, 0.015), (3.2, -0.005)].
Colours of the visual prompt: green grass, brown dirt, cyan puddle, dark mud, red obstacle,
purple rubble, grey asphalt and concrete, yellow vehicle, pink bush, the rest non-traversable.
Numbers: 0 1 2 3 4 5 6 7 8 9 10 11 12 15 20 25 30 0.5 1.5 -0.1 +0.2 {"speed": 1.0} 'curv'.
"""

QWEN_SPECIAL_TOKENS = (
    '<|endoftext|>',
    '<|im_start|>',
    '<|im_end|>',
    '<|object_ref_start|>',
    '<|object_ref_end|>',
    '<|box_start|>',
    '<|box_end|>',
    '<|quad_start|>',
    '<|quad_end|>',
    '<|vision_start|>',
    '<|vision_end|>',
    '<|vision_pad|>',
    '<|image_pad|>',
    '<|video_pad|>',
)

# The ChatML layout of Qwen2.5-VL's template: string or typed-part content, one
# <|vision_start|><|image_pad|><|vision_end|> per image, a default system message.
QWEN_CHAT_TEMPLATE = (
    "{% for message in messages %}"
    "{% if loop.first and message['role'] != 'system' %}"
    '<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n'
    '{% endif %}'
    "<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}{{ message['content'] }}"
    "{% else %}{% for part in message['content'] %}"
    "{% if part['type'] == 'image' or 'image' in part or 'image_url' in part %}"
    '<|vision_start|><|image_pad|><|vision_end|>'
    "{% elif part['type'] == 'video' %}<|vision_start|><|video_pad|><|vision_end|>"
    "{% elif 'text' in part %}{{ part['text'] }}{% endif %}"
    '{% endfor %}{% endif %}<|im_end|>\n'
    '{% endfor %}'
    '{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}'
)

MLLAMA_SPECIAL_TOKENS = (
    '<|begin_of_text|>',
    '<|end_of_text|>',
    '<|finetune_right_pad_id|>',
    '<|start_header_id|>',
    '<|end_header_id|>',
    '<|eom_id|>',
    '<|eot_id|>',
    '<|python_tag|>',
    '<|image|>',
)

# The Llama-3 header layout of Llama-3.2-Vision's template; like the real one it takes the
# system text from a string or from the first typed part.
MLLAMA_CHAT_TEMPLATE = (
    '{{ bos_token }}'
    '{% for message in messages %}'
    "<|start_header_id|>{{ message['role'] }}<|end_header_id|>\n\n"
    "{% if message['content'] is string %}{{ message['content'] | trim }}"
    "{% else %}{% for part in message['content'] %}"
    "{% if part['type'] == 'image' %}<|image|>"
    "{% elif part['type'] == 'text' %}{{ part['text'] | trim }}{% endif %}"
    '{% endfor %}{% endif %}<|eot_id|>'
    '{% endfor %}'
    '{% if add_generation_prompt %}<|start_header_id|>assistant<|end_header_id|>\n\n{% endif %}'
)

TOKENIZER_VOCAB = 600
MODEL_VOCAB = 640  # embedding rows: the tokenizer's ids plus headroom, a multiple of 64


def _train_tokenizer(special_tokens: tuple[str, ...]) -> object:
    """A byte-level BPE tokenizer of about TOKENIZER_VOCAB tokens, special tokens first."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers

    tokenizer = Tokenizer(models.BPE())
    tokenizer.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tokenizer.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=TOKENIZER_VOCAB,
        special_tokens=list(special_tokens),
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    lines = [line for line in TRAINING_TEXT.splitlines() if line.strip()]
    tokenizer.train_from_iterator(lines * 4, trainer)
    return tokenizer


def _fast_tokenizer(special_tokens: tuple[str, ...], **named_tokens: str
                    ) -> tuple[Any, dict[str, int]]:
    """The trained tokenizer as a transformers fast tokenizer, and its special tokens' ids."""
    from transformers import PreTrainedTokenizerFast

    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=_train_tokenizer(special_tokens), model_max_length=4096,
        **named_tokens)
    ids = {token: tokenizer.convert_tokens_to_ids(token) for token in special_tokens}
    return tokenizer, ids


def build_tiny_qwen2_5_vl(directory: Path | str, seed: int = 0) -> Path:
    """A tiny random Qwen2.5-VL checkpoint in `directory` (2 text layers, 2 vision blocks).

    Needs torchvision: transformers' Qwen2.5-VL processor always holds a video processor,
    and Qwen2VLVideoProcessor is torchvision-backed.
    """
    import torch
    from transformers import (
        Qwen2_5_VLConfig,
        Qwen2_5_VLForConditionalGeneration,
        Qwen2_5_VLProcessor,
        Qwen2VLImageProcessor,
        Qwen2VLVideoProcessor,
    )

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tokenizer, ids = _fast_tokenizer(QWEN_SPECIAL_TOKENS, eos_token='<|im_end|>',
                                     pad_token='<|endoftext|>')
    # Small images: at most 16 merged patches (tokens) per image keeps generation fast.
    pixels = {'min_pixels': 28 * 28 * 4, 'max_pixels': 28 * 28 * 16}
    processor = Qwen2_5_VLProcessor(
        image_processor=Qwen2VLImageProcessor(**pixels),
        video_processor=Qwen2VLVideoProcessor(**pixels),
        tokenizer=tokenizer,
        chat_template=QWEN_CHAT_TEMPLATE,
    )
    head_dim = 16
    config = Qwen2_5_VLConfig(
        text_config={
            'vocab_size': MODEL_VOCAB,
            'hidden_size': 4 * head_dim,
            'intermediate_size': 128,
            'num_hidden_layers': 2,
            'num_attention_heads': 4,
            'num_key_value_heads': 2,
            'max_position_embeddings': 4096,
            # mrope splits head_dim/2 rotary frequencies over (time, height, width).
            'rope_parameters': {
                'rope_type': 'default',
                'rope_theta': 1000000.0,
                'mrope_section': [2, 3, 3],
            },
            'bos_token_id': ids['<|endoftext|>'],
            'eos_token_id': ids['<|im_end|>'],
            'pad_token_id': ids['<|endoftext|>'],
        },
        vision_config={
            'depth': 2,
            'hidden_size': 32,
            'intermediate_size': 64,
            'num_heads': 2,
            'out_hidden_size': 4 * head_dim,
            'patch_size': 14,
            'spatial_merge_size': 2,
            'temporal_patch_size': 2,
            'window_size': 56,
            'fullatt_block_indexes': [1],
        },
        image_token_id=ids['<|image_pad|>'],
        video_token_id=ids['<|video_pad|>'],
        vision_start_token_id=ids['<|vision_start|>'],
        vision_end_token_id=ids['<|vision_end|>'],
    )
    torch.manual_seed(seed)
    model = Qwen2_5_VLForConditionalGeneration(config)
    generation = model.generation_config
    generation.bos_token_id = ids['<|endoftext|>']
    generation.eos_token_id = [ids['<|im_end|>'], ids['<|endoftext|>']]
    generation.pad_token_id = ids['<|endoftext|>']
    # The released checkpoint's generation_config.json is near-greedy (top_k 1, top_p 0.001):
    # the backend must override it, or the N chains of COT-SC would all be one chain.
    generation.do_sample = True
    generation.temperature = 0.1
    generation.top_k = 1
    generation.top_p = 0.001
    generation.repetition_penalty = 1.05
    model.save_pretrained(directory)
    processor.save_pretrained(directory)
    return directory


def build_tiny_mllama(directory: Path | str, seed: int = 0) -> Path:
    """A tiny random Mllama (Llama-3.2-Vision) checkpoint in `directory`.

    Text: 2 layers, the second a cross-attention layer; vision: 2 local + 1 global layers on
    56x56 tiles, at most 2 tiles per image.
    """
    import torch
    from transformers import (
        MllamaConfig,
        MllamaForConditionalGeneration,
        MllamaProcessor,
    )
    from transformers.models.mllama.image_processing_pil_mllama import MllamaImageProcessorPil

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tokenizer, ids = _fast_tokenizer(MLLAMA_SPECIAL_TOKENS, bos_token='<|begin_of_text|>',
                                     eos_token='<|eot_id|>',
                                     pad_token='<|finetune_right_pad_id|>')
    # The PIL-backed image processor, so that this model needs no torchvision.
    image_processor = MllamaImageProcessorPil(size={'height': 56, 'width': 56}, max_image_tiles=2)
    processor = MllamaProcessor(
        image_processor=image_processor, tokenizer=tokenizer, chat_template=MLLAMA_CHAT_TEMPLATE
    )
    vision_hidden = 32
    intermediate_layers = [0]
    config = MllamaConfig(
        vision_config={
            'hidden_size': vision_hidden,
            'num_hidden_layers': 2,
            'num_global_layers': 1,
            'attention_heads': 2,
            'intermediate_size': 64,
            # the vision output concatenates the last hidden state and the chosen layers
            'vision_output_dim': vision_hidden * (1 + len(intermediate_layers)),
            'intermediate_layers_indices': intermediate_layers,
            'image_size': 56,
            'patch_size': 14,
            'max_num_tiles': 2,
            'supported_aspect_ratios': [[1, 1], [1, 2], [2, 1]],
        },
        text_config={
            'vocab_size': MODEL_VOCAB,
            'hidden_size': 64,
            'intermediate_size': 128,
            'num_hidden_layers': 2,
            'num_attention_heads': 4,
            'num_key_value_heads': 2,
            'cross_attention_layers': [1],
            'max_position_embeddings': 4096,
            'rope_parameters': {'rope_type': 'default', 'rope_theta': 500000.0},
            'bos_token_id': ids['<|begin_of_text|>'],
            'eos_token_id': [ids['<|eot_id|>'], ids['<|end_of_text|>']],
            'pad_token_id': ids['<|finetune_right_pad_id|>'],
        },
        image_token_index=ids['<|image|>'],
    )
    torch.manual_seed(seed)
    model = MllamaForConditionalGeneration(config)
    generation = model.generation_config
    generation.bos_token_id = ids['<|begin_of_text|>']
    generation.eos_token_id = [ids['<|eot_id|>'], ids['<|end_of_text|>']]
    generation.pad_token_id = ids['<|finetune_right_pad_id|>']
    model.save_pretrained(directory)
    processor.save_pretrained(directory)
    return directory
