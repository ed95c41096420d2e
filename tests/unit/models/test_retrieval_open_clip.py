"""The open_clip backend end to end on a tiny randomly initialised model with open_clip's real
tokenizer: build, checkpoint to a file, reload through `pretrained=<file>`, preprocess, cache,
rank. Random weights say nothing about accuracy; this exercises the code paths."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from models.retrieval import (
    DEFAULT_POOL_DIR,
    EmbeddingCache,
    GoalPool,
    GoalRanker,
    OpenClipRetrieverConfig,
    build_retriever,
)
from models.retrieval.open_clip_backend import OpenClipRetriever

TINY_NAME = "VLFly-tiny-clip-test"
TINY_CONFIG = {
    "embed_dim": 32,
    "vision_cfg": {"image_size": 64, "layers": 2, "width": 64, "head_width": 32, "patch_size": 16},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 64, "heads": 2, "layers": 2},
}
PROMPTS = ["a photo of cat", "a photo of rocket", "a photo of moon"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("open_clip")
    config = folder / f"{TINY_NAME}.json"
    config.write_text(json.dumps(TINY_CONFIG))
    random_model = OpenClipRetriever(model=TINY_NAME, pretrained=None, model_config=config)
    checkpoint = folder / "tiny.pt"
    torch.save(random_model.state_dict(), checkpoint)
    reloaded = build_retriever(
        OpenClipRetrieverConfig(
            model=TINY_NAME, pretrained=str(checkpoint), model_config_path=str(config)
        )
    )
    return {"random": random_model, "reloaded": reloaded, "checkpoint": checkpoint}


class CountingRetriever:
    """Wraps a real retriever and counts image-embedding calls (the cache test's probe)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.model_id = inner.model_id
        self.logit_scale = inner.logit_scale
        self.images_embedded = 0

    def embed_images(self, images):
        self.images_embedded += len(images)
        return self.inner.embed_images(images)

    def embed_text(self, texts):
        return self.inner.embed_text(texts)


def test_embeddings_normalised_deterministic_and_reloaded_equal(tiny):
    pool = GoalPool.from_folder(DEFAULT_POOL_DIR)
    images = [pool.load_image(entry) for entry in pool]
    saved, reloaded = tiny["random"], tiny["reloaded"]
    first = saved.embed_images(images)
    assert first.shape == (10, 32) and first.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(first, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(saved.embed_images(images), first, atol=1e-6)
    np.testing.assert_allclose(reloaded.embed_images(images), first, atol=1e-5)
    text = saved.embed_text(PROMPTS)
    assert text.shape == (3, 32)
    np.testing.assert_allclose(np.linalg.norm(text, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(reloaded.embed_text(PROMPTS), text, atol=1e-5)
    # different prompts tokenise differently, so a real tokenizer is in the loop
    assert not np.allclose(text[0], text[1])
    assert saved.logit_scale == pytest.approx(1 / 0.07, rel=1e-4)  # open_clip's init value
    assert reloaded.logit_scale == pytest.approx(saved.logit_scale)
    assert reloaded.model_id.startswith(f"open_clip:{TINY_NAME}:file-")


def test_seeded_random_init_is_reproducible(tiny, tmp_path):
    config = tmp_path / f"{TINY_NAME}.json"
    config.write_text(json.dumps(TINY_CONFIG))
    again = OpenClipRetriever(model=TINY_NAME, pretrained=None, model_config=config)
    assert again.model_id == tiny["random"].model_id
    np.testing.assert_allclose(again.embed_text(PROMPTS), tiny["random"].embed_text(PROMPTS))


def test_ranking_through_cache_matches_direct_scores(tiny, tmp_path):
    pool = GoalPool.from_folder(DEFAULT_POOL_DIR)
    cache = EmbeddingCache(tmp_path / "cache")
    saved_ranker = GoalRanker(tiny["random"], pool, EmbeddingCache(tmp_path / "other"))
    counting = CountingRetriever(tiny["reloaded"])
    ranker = GoalRanker(counting, pool, cache, batch_size=4)
    for prompt in PROMPTS:
        got = ranker.rank(prompt, min_top1_p=0.0, min_margin=0.0)
        want = saved_ranker.rank(prompt, min_top1_p=0.0, min_margin=0.0)
        assert [e.path for e in got.entries] == [e.path for e in want.entries]
        np.testing.assert_allclose([e.p for e in got.entries], [e.p for e in want.entries], 1e-4)
        assert sum(e.p for e in got.entries) == pytest.approx(1.0)
        assert got.latency_ms > 0
    assert counting.images_embedded == 10  # once, however many queries

    # a second ranker (a new process, in effect) reads the cache: no image embedded
    second = CountingRetriever(tiny["reloaded"])
    ranked = GoalRanker(second, pool, EmbeddingCache(tmp_path / "cache")).rank(PROMPTS[0], top_k=3)
    assert second.images_embedded == 0 and len(ranked.entries) == 3


def test_changed_file_reembedded_alone_and_model_id_separates(tiny, tmp_path):
    from PIL import Image

    pool_dir = tmp_path / "pool"
    pool_dir.mkdir()
    for path in sorted(Path(DEFAULT_POOL_DIR).glob("*.jpg"))[:4]:
        (pool_dir / path.name).write_bytes(path.read_bytes())
    cache = EmbeddingCache(tmp_path / "cache")
    first = CountingRetriever(tiny["reloaded"])
    GoalRanker(first, GoalPool.from_folder(pool_dir), cache).prepare()
    assert first.images_embedded == 4

    victim = sorted(pool_dir.glob("*.jpg"))[1]
    with Image.open(victim) as image:
        image.transpose(Image.Transpose.FLIP_LEFT_RIGHT).save(victim, quality=85)
    second = CountingRetriever(tiny["reloaded"])
    ranker = GoalRanker(second, GoalPool.from_folder(pool_dir), cache)
    ranker.prepare()
    assert second.images_embedded == 1
    assert ranker.last_prepare_stats.misses == 1 and ranker.last_prepare_stats.hits == 3

    other = CountingRetriever(tiny["random"])  # same weights, other model_id: no reuse
    assert other.model_id != first.model_id
    GoalRanker(other, GoalPool.from_folder(pool_dir), cache).prepare()
    assert other.images_embedded == 4


def test_missing_checkpoint_is_model_unavailable(tmp_path):
    from companion.errors import ModelUnavailable

    with pytest.raises(ModelUnavailable):
        OpenClipRetriever(model="ViT-B-32", pretrained=str(tmp_path / "missing.pt"))
