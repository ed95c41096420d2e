"""The hf_clip backend on a tiny randomly initialised transformers CLIPModel, saved with
save_pretrained next to a real CLIP tokenizer (built offline from open_clip's packaged BPE
vocabulary) and loaded back from that folder."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from companion.errors import ModelUnavailable
from models.retrieval import (
    DEFAULT_POOL_DIR,
    EmbeddingCache,
    GoalPool,
    GoalRanker,
    HfClipRetrieverConfig,
    build_retriever,
)
from models.retrieval.hf_clip_backend import HfClipRetriever, clip_tokenizer_from_open_clip_vocab

PROMPTS = ["a photo of cat", "a photo of a coffee cup", "a photo of moon"]


@pytest.fixture(scope="module")
def tiny_folder(tmp_path_factory):
    import torch
    from transformers import CLIPConfig, CLIPImageProcessor, CLIPModel

    folder = tmp_path_factory.mktemp("hf_clip") / "tiny-clip"
    config = CLIPConfig(
        text_config={
            "vocab_size": 49408,
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_hidden_layers": 2,
            "num_attention_heads": 2,
            "max_position_embeddings": 77,
            "bos_token_id": 49406,
            "eos_token_id": 49407,
            "pad_token_id": 49407,
        },
        vision_config={
            "image_size": 32,
            "patch_size": 8,
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_hidden_layers": 2,
            "num_attention_heads": 2,
        },
        projection_dim=16,
    )
    torch.manual_seed(0)
    model = CLIPModel(config).eval()
    model.save_pretrained(folder)
    clip_tokenizer_from_open_clip_vocab().save_pretrained(folder)
    CLIPImageProcessor(
        size={"shortest_edge": 32}, crop_size={"height": 32, "width": 32}
    ).save_pretrained(folder)
    return folder, model


@pytest.fixture(scope="module")
def retriever(tiny_folder):
    return build_retriever(HfClipRetrieverConfig(model_path=str(tiny_folder[0])))


def test_tokenizer_built_offline_matches_open_clip_ids():
    import open_clip

    hf = clip_tokenizer_from_open_clip_vocab()
    reference = open_clip.get_tokenizer("ViT-B-32")
    for text in ["a photo of a cat", "A Photo of the blue gift-box, 3 times!!"]:
        ids = reference([text])[0].tolist()
        assert hf(text)["input_ids"] == ids[: ids.index(49407) + 1]


def test_scores_equal_the_models_own_logits(tiny_folder, retriever):
    import torch
    from PIL import Image
    from transformers import CLIPImageProcessor, CLIPTokenizer

    folder, model = tiny_folder
    pool = GoalPool.from_folder(DEFAULT_POOL_DIR)
    images = [pool.load_image(entry) for entry in pool]
    image_emb = retriever.embed_images(images)
    text_emb = retriever.embed_text(PROMPTS)
    assert image_emb.shape == (10, 16) and text_emb.shape == (3, 16)
    np.testing.assert_allclose(np.linalg.norm(image_emb, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(retriever.embed_images(images), image_emb, atol=1e-6)
    assert retriever.logit_scale == pytest.approx(float(model.logit_scale.detach().exp()))

    # the in-memory model's forward pass (its own processor + tokenizer) gives the same logits
    processor = CLIPImageProcessor.from_pretrained(folder)
    tokenizer = CLIPTokenizer.from_pretrained(folder)
    pixels = processor(images=[Image.fromarray(a) for a in images], return_tensors="pt")
    tokens = tokenizer(PROMPTS, padding=True, return_tensors="pt")
    with torch.inference_mode():
        out = model(pixel_values=pixels["pixel_values"], **tokens)
    expected = out.logits_per_text.numpy()
    np.testing.assert_allclose(retriever.logit_scale * text_emb @ image_emb.T, expected, atol=1e-3)


def test_folder_without_tokenizer_uses_open_clip_vocabulary(tiny_folder, retriever, tmp_path):
    folder, _ = tiny_folder
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("config.json", "model.safetensors"):
        shutil.copy(folder / name, bare / name)
    fallback = HfClipRetriever(bare)
    np.testing.assert_allclose(
        fallback.embed_text(PROMPTS), retriever.embed_text(PROMPTS), atol=1e-5
    )
    pool = GoalPool.from_folder(DEFAULT_POOL_DIR)
    image = [pool.load_image(pool.entries[0])]
    np.testing.assert_allclose(
        fallback.embed_images(image), retriever.embed_images(image), atol=1e-4
    )


def test_ranking_via_cache(retriever, tmp_path):
    pool = GoalPool.from_folder(DEFAULT_POOL_DIR)
    cache = EmbeddingCache(tmp_path)
    first = GoalRanker(retriever, pool, cache)
    ranking = first.rank("a photo of cat", top_k=4, min_top1_p=0.0, min_margin=0.0)
    assert len(ranking.entries) == 4 and first.last_prepare_stats.misses == 10
    second = GoalRanker(retriever, pool, cache)
    again = second.rank("a photo of cat", top_k=4, min_top1_p=0.0, min_margin=0.0)
    assert second.last_prepare_stats.hits == 10
    assert [e.path for e in again.entries] == [e.path for e in ranking.entries]
    probs = [e.p for e in again.entries]
    assert probs == sorted(probs, reverse=True)


def test_bad_folders_are_model_unavailable(tmp_path):
    with pytest.raises(ModelUnavailable, match=r"config\.json"):
        HfClipRetriever(tmp_path)
    (tmp_path / "config.json").write_text('{"model_type": "bert"}')
    with pytest.raises(ModelUnavailable, match="bert"):
        HfClipRetriever(tmp_path)
