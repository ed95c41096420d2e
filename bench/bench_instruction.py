"""Instruction-encoder grounding accuracy and latency on the bundled grounding set.

For each backend: item accuracy on direct and indirect instructions, how often the resilient
wrapper fell back (and the accuracy of the LLM alone, counting a fallback as a miss), and
latency per instruction (p50, p90; model load excluded, reported separately). `none` is the
paper's "w/o prompting" ablation: the raw instruction is the CLIP prompt and the encoder
chooses nothing, so its item accuracy is "n/a" (its retrieval accuracy belongs to the
retriever benchmark).

    python bench/bench_instruction.py [--json out.json] [--backends embedding,llama_cpp,none]
        [--openai-base-url http://127.0.0.1:8000/v1 --openai-model M] [--transformers-path DIR]

Backends: embedding, llama_cpp (packaged Gemma 3 270M, few-shot), llama_cpp_zeroshot,
llama_cpp_constrained (few-shot + a grammar that admits only listed names), openai,
transformers, none.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import statistics
import sys
import time
from pathlib import Path

try:
    import models  # noqa: F401
except ImportError:  # run from a checkout without the package installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models.instruction import (
    DEFAULT_ITEMS,
    EmbeddingEncoderConfig,
    LlamaCppEncoderConfig,
    OpenAiEncoderConfig,
    PassthroughEncoderConfig,
    TransformersEncoderConfig,
    build_encoder,
    load_grounding_set,
)

GOAL_DIRECT = 0.90
GOAL_INDIRECT = 0.75


def config_for(name: str, args: argparse.Namespace) -> object:
    if name == "embedding":
        return EmbeddingEncoderConfig()
    if name == "llama_cpp":
        return LlamaCppEncoderConfig(few_shot=True)
    if name == "llama_cpp_zeroshot":
        return LlamaCppEncoderConfig(few_shot=False)
    if name == "llama_cpp_constrained":
        return LlamaCppEncoderConfig(few_shot=True, constrain=True)
    if name == "none":
        return PassthroughEncoderConfig()
    if name == "openai":
        if not args.openai_base_url or not args.openai_model:
            raise SystemExit("openai needs --openai-base-url and --openai-model")
        return OpenAiEncoderConfig(base_url=args.openai_base_url, model=args.openai_model)
    if name == "transformers":
        if not args.transformers_path:
            raise SystemExit("transformers needs --transformers-path")
        return TransformersEncoderConfig(model_path=args.transformers_path)
    raise SystemExit(f"unknown backend {name!r}")


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    index = min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))
    return ordered[index]


def run_backend(name: str, args: argparse.Namespace) -> dict:
    examples = load_grounding_set()
    start = time.perf_counter()
    encoder = build_encoder(config_for(name, args))  # type: ignore[arg-type]
    load_s = time.perf_counter() - start
    rows = []
    try:
        encoder.encode("warm up", DEFAULT_ITEMS)  # first call pays lazy allocations
        for example in examples:
            result = encoder.encode(example.instruction, DEFAULT_ITEMS)
            rows.append(
                {
                    "instruction": example.instruction,
                    "kind": example.kind,
                    "expected": example.item,
                    "item": result.item,
                    "correct": result.item == example.item,
                    "fell_back": result.fell_back,
                    "raw_reply": result.raw_reply,
                    "note": result.note,
                    "latency_ms": result.latency_ms,
                }
            )
    finally:
        encoder.close()
    summary: dict = {"backend": name, "load_s": round(load_s, 3), "n": len(rows)}
    for kind in ("direct", "indirect"):
        part = [r for r in rows if r["kind"] == kind]
        if name == "none":
            summary[f"acc_{kind}"] = "n/a"
            summary[f"llm_only_acc_{kind}"] = "n/a"
        else:
            summary[f"acc_{kind}"] = sum(r["correct"] for r in part) / len(part)
            summary[f"llm_only_acc_{kind}"] = sum(
                r["correct"] and not r["fell_back"] for r in part
            ) / len(part)
        summary[f"fallback_rate_{kind}"] = sum(r["fell_back"] for r in part) / len(part)
    latencies = [r["latency_ms"] for r in rows]
    summary["latency_p50_ms"] = round(statistics.median(latencies), 2)
    summary["latency_p90_ms"] = round(percentile(latencies, 0.9), 2)
    summary["rows"] = rows
    return summary


def fmt(value: object) -> str:
    return f"{100 * value:5.1f}%" if isinstance(value, float) else f"{value!s:>6}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", default="embedding,llama_cpp,llama_cpp_zeroshot,none")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--openai-base-url")
    parser.add_argument("--openai-model")
    parser.add_argument("--transformers-path")
    parser.add_argument("--show-misses", action="store_true")
    args = parser.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    logging.getLogger("models.instruction.resilient").setLevel(logging.ERROR)  # fallbacks counted

    results = [run_backend(name.strip(), args) for name in args.backends.split(",") if name]
    n = results[0]["n"] if results else 0
    print(f"grounding set: {n} instructions, {len(DEFAULT_ITEMS)} items; {os.cpu_count()} cores")
    header = (
        f"{'backend':<20} {'direct':>7} {'indirect':>8} {'LLM-only d/i':>15} "
        f"{'fallback d/i':>15} {'p50 ms':>8} {'p90 ms':>8} {'load s':>7}"
    )
    print(header)
    print("-" * len(header))
    for r in results:
        print(
            f"{r['backend']:<20} {fmt(r['acc_direct']):>7} {fmt(r['acc_indirect']):>8} "
            f"{fmt(r['llm_only_acc_direct'])}/{fmt(r['llm_only_acc_indirect'])} "
            f"{fmt(r['fallback_rate_direct'])}/{fmt(r['fallback_rate_indirect'])} "
            f"{r['latency_p50_ms']:>8.1f} {r['latency_p90_ms']:>8.1f} {r['load_s']:>7.2f}"
        )
    scored = [r for r in results if isinstance(r["acc_direct"], float)]
    if scored:
        best = max(scored, key=lambda r: r["acc_direct"] + r["acc_indirect"])
        ok = best["acc_direct"] >= GOAL_DIRECT and best["acc_indirect"] >= GOAL_INDIRECT
        print(
            f"best: {best['backend']} (goal >= {GOAL_DIRECT:.0%} direct, "
            f">= {GOAL_INDIRECT:.0%} indirect: {'met' if ok else 'NOT met'})"
        )
    if args.show_misses:
        for r in results:
            for row in r["rows"]:
                if not row["correct"] and r["backend"] != "none":
                    print(
                        f"  {r['backend']}: {row['instruction']!r} -> {row['item']} "
                        f"(want {row['expected']}; reply {row['raw_reply'][:60]!r})"
                    )
    if args.json:
        payload = {"machine": platform.machine(), "cores": os.cpu_count(), "results": results}
        args.json.write_text(json.dumps(payload, indent=2))


if __name__ == "__main__":
    main()
