"""The offline `imagenet_conse` retriever on its real shipped weights (EfficientNet-Lite0 +
MiniLM) over the bundled goal pool. It asserts what the backend measurably gets right, and the
safety property that matters more: what it cannot see, it flags as ambiguous instead of being
confidently wrong (see models/retrieval/MODEL_CARD.md)."""

from __future__ import annotations

import numpy as np
import pytest

from models.instruction import DEFAULT_ITEMS
from models.retrieval import (
    DEFAULT_POOL_DIR,
    EmbeddingCache,
    GoalPool,
    GoalRanker,
    OfflineRetrieverConfig,
    build_retriever,
)
from models.retrieval.offline_backend import ImagenetConseRetriever

ITEMS = [item.name for item in DEFAULT_ITEMS]  # the bundled pool holds one image each
SEEN_BY_IMAGENET = ["cat", "coffee cup", "rocket", "motorcycle", "camera"]


@pytest.fixture(scope="module")
def retriever(tmp_path_factory):
    return ImagenetConseRetriever(cache_dir=tmp_path_factory.mktemp("classes"))


@pytest.fixture(scope="module")
def ranker(retriever, tmp_path_factory):
    pool = GoalPool.from_folder(DEFAULT_POOL_DIR)
    return GoalRanker(retriever, pool, EmbeddingCache(tmp_path_factory.mktemp("cache")))


def test_config_defaults_build_the_same_model():
    config = OfflineRetrieverConfig()
    assert (config.type, config.top_k, config.logit_scale) == ("imagenet_conse", 5, 30.0)


def test_embeddings_shape_norm_and_determinism(retriever):
    pool = GoalPool.from_folder(DEFAULT_POOL_DIR)
    images = [pool.load_image(entry) for entry in pool]
    first = retriever.embed_images(images)
    assert first.shape == (10, 384) and first.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(first, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(retriever.embed_images(images[::-1])[::-1], first, atol=1e-5)
    assert retriever.embed_text(["a photo of a cat"]).shape == (1, 384)
    assert "efficientnet-lite0" in retriever.model_id and ":k5:" in retriever.model_id


def test_classifier_sees_the_imagenet_classes(retriever):
    pool = GoalPool.from_folder(DEFAULT_POOL_DIR)
    by_label = {entry.label: pool.load_image(entry) for entry in pool}
    probs = retriever.class_probabilities([by_label["cat"], by_label["coffee cup"]])
    names = retriever.class_names
    top_cat = {names[i] for i in np.argsort(-probs[0])[:3]}
    assert top_cat & {"tabby", "tiger cat", "Egyptian cat"}
    assert names[int(np.argmax(probs[1]))] == "espresso"


@pytest.mark.parametrize("item", ["cat", "coffee cup", "rocket", "motorcycle", "camera"])
def test_items_imagenet_knows_rank_first(ranker, item):
    for prompt in (f"a photo of a {item}", f"a photo of {item}"):
        ranking = ranker.rank(prompt)
        assert ranking.best.label == item, (prompt, [(e.label, e.p) for e in ranking.entries])


def test_cat_and_coffee_cup_are_confident(ranker):
    for item in ("cat", "coffee cup"):
        ranking = ranker.rank(f"a photo of {item}")
        assert not ranking.ambiguous and ranking.best.p > 0.9
    top = ranker.rank("a photo of cat", top_k=3).as_dict()
    assert top["ranking"][0]["label"] == "cat" and len(top["ranking"]) == 3
    assert top["ranking"][0]["image"].endswith("cat.jpg") and top["ambiguous"] is False


def test_never_confidently_wrong_on_the_bundled_pool(ranker):
    """Items ImageNet lacks (astronaut, coins, moon, a blue gift box, a horse silhouette) may be
    missed, but then the default thresholds must flag the ranking as ambiguous."""
    for item in ITEMS:
        ranking = ranker.rank(f"a photo of {item}")
        assert ranking.best.label == item or ranking.ambiguous, (
            item,
            [(e.label, round(e.p, 2)) for e in ranking.entries[:3]],
        )


def test_factory_builds_it(monkeypatch, tmp_path):
    monkeypatch.setenv("VLFLY_CACHE_DIR", str(tmp_path))  # keep ~/.cache untouched
    built = build_retriever(OfflineRetrieverConfig(top_k=3, logit_scale=20.0))
    assert built.logit_scale == 20.0 and ":k3:" in built.model_id
