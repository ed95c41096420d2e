"""Goal retrieval: top-1 accuracy on the bundled pool, per-query latency at 10 / 100 / 1000
cached pool images, and the one-off pool embedding time, per retriever.

- `imagenet_conse` runs on its real shipped weights (accuracy is meaningful).
- `open_clip` ViT-B-32 and `hf_clip` (a ViT-B/32-sized CLIPModel) run with RANDOM weights: no
  CLIP weights ship offline, so their rows are "random weights, latency only".
Prompts are "a photo of <item>" for the ten items (the instruction encoder's output format).
Bigger pools are the ten photos augmented (random crops, flips, brightness), in a temp dir,
with a fresh embedding cache; latency is measured after the pool is cached.

    python bench/bench_retrieval.py [--json out.json] [--sizes 10 100 1000]
        [--retrievers imagenet_conse open_clip hf_clip] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

# Hide triton when absent-by-choice: CPU inference never needs it, and importing it after
# Mesa's LLVM is loaded (EGL) segfaults; see tests/unit/models/test_retrieval_open_clip.py.
sys.modules.setdefault("triton", None)

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from models.instruction import DEFAULT_ITEMS  # noqa: E402
from models.retrieval import (  # noqa: E402
    DEFAULT_POOL_DIR,
    EmbeddingCache,
    GoalPool,
    GoalRanker,
    GoalRetriever,
    score_pool,
)

SITL_POOL_DIR = DEFAULT_POOL_DIR.parent / "goal_pool_sitl"  # python -m sitl.goal_views
ITEMS = [item.name for item in DEFAULT_ITEMS]  # the bundled pool holds one image each
GOAL_MS_AT_1000 = 50.0


def augmented_pool(folder: Path, size: int, seed: int = 0) -> Path:
    """`size` images: the ten photos first, then random crops / flips / brightness of them."""
    rng = np.random.default_rng(seed)
    sources = sorted(DEFAULT_POOL_DIR.glob("*.jpg"))
    folder.mkdir(parents=True, exist_ok=True)
    for index in range(size):
        source = sources[index % len(sources)]
        with Image.open(source) as opened:
            image = opened.convert("RGB")
        if index >= len(sources):
            w, h = image.size
            scale = rng.uniform(0.6, 0.95)
            cw, ch = int(w * scale), int(h * scale)
            left, top = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
            image = image.crop((left, top, left + cw, top + ch))
            if rng.random() < 0.5:
                image = image.transpose(Image.Transpose.FLIP_LEFT_RIGHT)
            pixels = np.asarray(image, np.float32) * rng.uniform(0.8, 1.2)
            image = Image.fromarray(np.clip(pixels, 0, 255).astype(np.uint8))
        image.save(folder / f"{index:04d}_{source.stem}.jpg", quality=85)
    return folder


def build(name: str, work: Path) -> tuple[GoalRetriever, str]:
    if name == "imagenet_conse":
        from models.retrieval.offline_backend import ImagenetConseRetriever

        return ImagenetConseRetriever(cache_dir=work / "classes"), "real weights"
    if name == "open_clip":
        from models.retrieval.open_clip_backend import OpenClipRetriever

        return OpenClipRetriever("ViT-B-32", pretrained=None), "random weights, latency only"
    if name == "hf_clip":
        import torch
        from transformers import CLIPConfig, CLIPModel

        from models.retrieval.hf_clip_backend import (
            HfClipRetriever,
            clip_tokenizer_from_open_clip_vocab,
        )

        folder = work / "hf-clip-vit-b-32-random"
        torch.manual_seed(0)
        CLIPModel(CLIPConfig()).save_pretrained(folder)  # default config = ViT-B/32 sizes
        clip_tokenizer_from_open_clip_vocab().save_pretrained(folder)
        return HfClipRetriever(folder), "random weights, latency only"
    raise SystemExit(f"unknown retriever {name}")


def top1(ranker: GoalRanker, items: list[str]) -> tuple[int, list[str]]:
    """How many items' prompts rank their own image first, and the misses."""
    hits, misses = 0, []
    for item in items:
        best = ranker.rank(f"a photo of {item}").best.label
        if best == item:
            hits += 1
        else:
            misses.append(f"{item}->{best}")
    return hits, misses


def run_one(name: str, sizes: list[int], rounds: int, work: Path) -> dict:
    start = time.perf_counter()
    retriever, weights = build(name, work)
    load_s = time.perf_counter() - start
    prompts = [f"a photo of {item}" for item in ITEMS]
    hits, misses = top1(GoalRanker(retriever, GoalPool.from_folder(DEFAULT_POOL_DIR)), ITEMS)
    sitl_pool = GoalPool.from_folder(SITL_POOL_DIR)
    sitl_items = [entry.label for entry in sitl_pool.entries]
    sitl_hits, sitl_misses = top1(GoalRanker(retriever, sitl_pool), sitl_items)
    result = {
        "retriever": name,
        "model_id": retriever.model_id,
        "weights": weights,
        "load_s": load_s,
        "top1_accuracy": hits / len(ITEMS),
        "misses": misses,
        "sitl_views_top1_accuracy": sitl_hits / len(sitl_items),
        "sitl_views_items": len(sitl_items),
        "sitl_views_misses": sitl_misses,
        "sizes": {},
    }
    for size in sizes:
        pool = GoalPool.from_folder(augmented_pool(work / f"pool_{size}", size))
        cache = EmbeddingCache(work / f"cache_{name}")
        ranker = GoalRanker(retriever, pool, cache)
        ranker.prepare()
        embed_s = ranker.last_prepare_s or 0.0
        warm = GoalRanker(retriever, pool, cache)
        warm.prepare()  # from the disk cache, as at the next mission start
        ranker.rank(prompts[0])  # warm-up
        latencies = [ranker.rank(p).latency_ms for _ in range(rounds) for p in prompts]
        # the part that grows with the pool: one (N, D) x (D,) product + softmax + sort
        text = retriever.embed_text(prompts[:1])[0]
        score_ms = []
        for _ in range(50):
            begin = time.perf_counter()
            score_pool(text, ranker.pool_embeddings, retriever.logit_scale)
            score_ms.append(1000.0 * (time.perf_counter() - begin))
        result["sizes"][str(size)] = {
            "embed_ms_per_image": 1000.0 * embed_s / size,
            "cached_load_ms": 1000.0 * (warm.last_prepare_s or 0.0),
            "query_p50_ms": statistics.median(latencies),
            "query_max_ms": max(latencies),
            "score_only_p50_ms": statistics.median(score_ms),
        }
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path)
    parser.add_argument("--sizes", type=int, nargs="*", default=[10, 100, 1000])
    parser.add_argument(
        "--retrievers", nargs="*", default=["imagenet_conse", "open_clip", "hf_clip"]
    )
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    results = []
    with tempfile.TemporaryDirectory(prefix="bench_retrieval_") as tmp:
        for name in args.retrievers:
            print(f"... {name}", flush=True)
            results.append(run_one(name, args.sizes, args.rounds, Path(tmp) / name))
    header = f"{'retriever':<16}{'weights':<30}{'top-1':>6}{'load s':>8}"
    for size in args.sizes:
        header += f"{f'q@{size} ms':>11}"
    header += f"{'score@max ms':>13}{'embed ms/img':>13}{'cache load ms':>14}"
    print("\n" + header)
    for row in results:
        line = f"{row['retriever']:<16}{row['weights']:<30}"
        accuracy = f"{row['top1_accuracy']:.0%}" if row["weights"] == "real weights" else "n/a"
        line += f"{accuracy:>6}{row['load_s']:>8.1f}"
        for size in args.sizes:
            line += f"{row['sizes'][str(size)]['query_p50_ms']:>11.1f}"
        biggest = row["sizes"][str(max(args.sizes))]
        line += f"{biggest['score_only_p50_ms']:>13.2f}{biggest['embed_ms_per_image']:>13.1f}"
        line += f"{biggest['cached_load_ms']:>14.0f}"
        print(line)
        if row["weights"] == "real weights":
            print(f"    misses: {', '.join(row['misses']) or 'none'}")
            print(
                f"    rendered SITL goal views ({row['sitl_views_items']} items): top-1 "
                f"{row['sitl_views_top1_accuracy']:.0%}, misses: "
                f"{', '.join(row['sitl_views_misses']) or 'none'}"
            )
    print(
        f"(query = text embedding + scoring, p50 over {args.rounds}x10 prompts; score = the "
        f"pool-size-dependent part alone; embed / cache load at {max(args.sizes)} images; "
        f"goal <= {GOAL_MS_AT_1000:.0f} ms per query at 1000; "
        f"{os.cpu_count()} CPU cores)"
    )
    if args.json:
        payload = {
            "benchmark": "retrieval",
            "host": {"cpus": os.cpu_count(), "python": platform.python_version()},
            "prompts": "a photo of <item>",
            "results": results,
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
