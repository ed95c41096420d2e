"""Scoring, pools and the embedding cache (no model weights needed)."""

from __future__ import annotations

import logging
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from companion.errors import ConfigError
from models.instruction import DEFAULT_ITEMS
from models.retrieval import DEFAULT_POOL_DIR, EmbeddingCache, GoalPool, score_pool
from models.retrieval.base import l2_normalise
from models.retrieval.cache import default_cache_dir
from models.retrieval.pool import natural_key

ITEMS = [item.name for item in DEFAULT_ITEMS]  # the bundled pool holds one image each


def _write_image(path: Path, value: int, size=(24, 16)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.full((size[1], size[0], 3), value, np.uint8)).save(path)
    return path


# --- scoring ---------------------------------------------------------------------------------


def test_score_pool_softmax_ranking_and_confident_flag():
    pool = l2_normalise(np.eye(3, 4, dtype=np.float32))
    query = l2_normalise(np.array([1.0, 0.2, 0.0, 0.0]))
    scores = score_pool(query, pool, logit_scale=10.0, min_top1_p=0.5, min_margin=0.2)
    assert scores.order.tolist() == [0, 1, 2]
    assert scores.p.sum() == pytest.approx(1.0)
    assert scores.p[0] > 0.5 and not scores.ambiguous and scores.reason is None
    assert scores.cosine[0] == pytest.approx(float(query[0]), abs=1e-6)
    # probabilities are softmax(scale * cos) over the pool
    logits = 10.0 * (pool @ query).astype(np.float64)
    expected = np.exp(logits - logits.max()) / np.exp(logits - logits.max()).sum()
    np.testing.assert_allclose(scores.p, expected[scores.order], rtol=1e-5)


def test_near_tie_is_ambiguous_by_margin_and_low_top1_by_probability():
    a = l2_normalise(np.array([1.0, 0.0, 0.0]))
    b = l2_normalise(np.array([0.0, 1.0, 0.0]))
    c = l2_normalise(np.array([0.0, 0.0, 1.0]))
    near_tie = l2_normalise(np.array([1.0, 0.995, 0.0]))  # a and b almost equally similar
    scores = score_pool(near_tie, np.stack([a, b, c]), 30.0, min_top1_p=0.3, min_margin=0.2)
    assert scores.ambiguous and "margin" in scores.reason
    assert scores.order[:2].tolist() == [0, 1]
    # same query with a lax margin: the top-1 probability (~0.5) still fails a 0.6 floor
    scores = score_pool(near_tie, np.stack([a, b, c]), 30.0, min_top1_p=0.6, min_margin=0.0)
    assert scores.ambiguous and "top-1 probability" in scores.reason
    clear = score_pool(a, np.stack([a, b, c]), 30.0, min_top1_p=0.6, min_margin=0.2)
    assert not clear.ambiguous


def test_score_pool_rejects_empty_and_mismatched():
    with pytest.raises(ValueError):
        score_pool(np.ones(3), np.zeros((0, 3)), 10.0)
    with pytest.raises(ValueError):
        score_pool(np.ones(3), np.ones((2, 4)), 10.0)


# --- pools -----------------------------------------------------------------------------------


def test_bundled_pool_has_the_ten_small_item_photos():
    pool = GoalPool.from_folder(DEFAULT_POOL_DIR)
    assert pool.layout == "images" and pool.skipped_count == 0
    assert sorted(entry.label for entry in pool) == sorted(ITEMS)
    for entry in pool:
        assert entry.path.stat().st_size < 40_000
        with Image.open(entry.path) as image:
            assert max(image.size) <= 320 and image.mode == "RGB"


def test_make_pool_is_deterministic_and_matches_bundled(tmp_path):
    sys.path.insert(0, str(DEFAULT_POOL_DIR.parent))
    try:
        import make_pool
    finally:
        sys.path.remove(str(DEFAULT_POOL_DIR.parent))
    written = make_pool.write_pool(tmp_path)
    assert len(written) == 10
    for path in written:
        assert path.read_bytes() == (DEFAULT_POOL_DIR / path.name).read_bytes()


def test_natural_sort_order():
    names = ["10.jpg", "2.jpg", "1.jpg", "0.jpg", "9.jpg"]
    assert sorted(names, key=natural_key) == ["0.jpg", "1.jpg", "2.jpg", "9.jpg", "10.jpg"]


def test_routes_pool_goal_is_last_image_in_natural_order(tmp_path):
    for route, count in (("kitchen", 11), ("garage", 3)):
        for index in range(count):
            _write_image(tmp_path / route / f"{index}.jpg", value=index * 10)
    pool = GoalPool.from_folder(tmp_path)
    assert pool.layout == "routes"
    goals = {entry.route: entry.path.name for entry in pool}
    assert goals == {"kitchen": "10.jpg", "garage": "2.jpg"}
    assert [entry.label for entry in pool] == ["garage", "kitchen"]


def test_empty_pool_is_a_clear_config_error(tmp_path):
    with pytest.raises(ConfigError, match=str(tmp_path)):
        GoalPool.from_folder(tmp_path)
    (tmp_path / "route_a").mkdir()  # a route with no image is no goal either
    with pytest.raises(ConfigError, match="no readable goal image"):
        GoalPool.from_folder(tmp_path)


def test_missing_or_unreadable_folder_is_a_clear_config_error(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        GoalPool.from_folder(tmp_path / "nope")
    a_file = _write_image(tmp_path / "x.png", 1)
    with pytest.raises(ConfigError, match="not a folder"):
        GoalPool.from_folder(a_file)
    if os.geteuid() == 0:
        pytest.skip("root reads any folder; permission check not testable here")
    locked = tmp_path / "locked"
    _write_image(locked / "a.jpg", 5)
    locked.chmod(0)
    try:
        with pytest.raises(ConfigError, match="cannot be read"):
            GoalPool.from_folder(locked)
    finally:
        locked.chmod(0o755)


def test_non_image_files_are_skipped_with_a_warning_and_counted(tmp_path, caplog):
    _write_image(tmp_path / "cat.jpg", 100)
    (tmp_path / "notes.txt").write_text("not an image")
    (tmp_path / "broken.jpg").write_bytes(b"\xff\xd8\xff garbage, truncated jpeg")
    with caplog.at_level(logging.WARNING, logger="models.retrieval.pool"):
        pool = GoalPool.from_folder(tmp_path)
    assert [entry.label for entry in pool] == ["cat"]
    assert pool.skipped_count == 2
    assert {p.name for p in pool.skipped} == {"notes.txt", "broken.jpg"}
    assert "notes.txt" in caplog.text and "broken.jpg" in caplog.text


# --- cache -----------------------------------------------------------------------------------


class MeanColour:
    """A real (if crude) image embedding: normalised mean RGB + 1; counts the files it sees."""

    def __init__(self) -> None:
        self.seen: list[str] = []

    def __call__(self, paths: list[Path]) -> np.ndarray:
        self.seen.extend(path.name for path in paths)
        rows = []
        for path in paths:
            with Image.open(path) as image:
                rgb = np.asarray(image.convert("RGB"), np.float32).mean(axis=(0, 1)) / 255
            rows.append(np.append(rgb, 1.0))
        return l2_normalise(np.stack(rows))


def test_cache_reuses_reembeds_only_changed_files_and_separates_models(tmp_path):
    pool_dir = tmp_path / "pool"
    paths = [_write_image(pool_dir / f"{i}.png", value=20 * i) for i in range(4)]
    cache = EmbeddingCache(tmp_path / "cache")
    compute = MeanColour()
    first, stats = cache.embed_files("model-a", paths, compute)
    assert stats.misses == 4 and stats.hits == 0 and len(compute.seen) == 4

    compute.seen.clear()
    again, stats = EmbeddingCache(tmp_path / "cache").embed_files("model-a", paths, compute)
    assert compute.seen == [] and stats.hits == 4
    np.testing.assert_array_equal(first, again)

    _write_image(paths[2], value=250)  # the content changes, the name does not
    changed, stats = cache.embed_files("model-a", paths, compute)
    assert compute.seen == ["2.png"] and stats.misses == 1 and stats.hits == 3
    assert not np.allclose(changed[2], first[2])
    np.testing.assert_array_equal(changed[[0, 1, 3]], first[[0, 1, 3]])

    compute.seen.clear()
    cache.embed_files("model-b", paths, compute)
    assert sorted(compute.seen) == ["0.png", "1.png", "2.png", "3.png"]

    # a copy under another name is the same content: reused
    compute.seen.clear()
    shutil.copy(paths[0], pool_dir / "copy.png")
    cache.embed_files("model-a", [pool_dir / "copy.png"], compute)
    assert compute.seen == []
    # no temp files left behind by the write-then-rename
    assert not list((tmp_path / "cache").rglob("*.tmp"))


def test_corrupt_cache_entry_is_recomputed(tmp_path):
    path = _write_image(tmp_path / "a.png", 77)
    cache = EmbeddingCache(tmp_path / "cache")
    compute = MeanColour()
    reference, _ = cache.embed_files("m", [path], compute)
    for entry in cache.model_dir("m").glob("*.npy"):
        entry.write_bytes(b"not numpy")
    compute.seen.clear()
    again, stats = cache.embed_files("m", [path], compute)
    assert compute.seen == ["a.png"] and stats.misses == 1
    np.testing.assert_allclose(again, reference)


def test_cache_dir_from_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("VLFLY_CACHE_DIR", str(tmp_path / "c"))
    assert default_cache_dir() == tmp_path / "c"
    assert EmbeddingCache().cache_dir == tmp_path / "c"
    monkeypatch.delenv("VLFLY_CACHE_DIR")
    assert default_cache_dir() == Path.home() / ".cache" / "vlfly" / "embeddings"


def test_concurrent_writers_of_the_same_entries_leave_a_valid_cache(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    paths = [_write_image(tmp_path / "pool" / f"{i}.png", value=9 * i) for i in range(12)]
    cache_dir = tmp_path / "cache"

    def embed_all(_):
        return EmbeddingCache(cache_dir).embed_files("m", paths, MeanColour(), batch_size=1)[0]

    with ThreadPoolExecutor(max_workers=6) as pool:
        results = list(pool.map(embed_all, range(6)))
    for matrix in results[1:]:
        np.testing.assert_array_equal(matrix, results[0])
    assert not list(cache_dir.rglob("*.tmp"))
    compute = MeanColour()
    again, stats = EmbeddingCache(cache_dir).embed_files("m", paths, compute)
    assert stats.hits == 12 and compute.seen == []
    np.testing.assert_array_equal(again, results[0])
