"""On-disk embedding cache keyed by (model_id, sha256 of the file's bytes).

Layout: `<cache_dir>/<sha256(model_id)[:16]>/model.json` (the full model id, for humans) and one
`<content sha256>.npy` per embedded image. Keying by content (not path or mtime) means a changed
file is re-embedded and nothing else, a renamed or copied file is reused, and a different model
never sees another model's vectors. Writers go through a temp file in the same folder and
`os.replace` (atomic on POSIX and Windows), so concurrent writers of the same key race
harmlessly: both write identical bytes and the last rename wins; readers never see half a file.
A corrupt or mismatched entry is treated as a miss and overwritten.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

CACHE_ENV = "VLFLY_CACHE_DIR"


def default_cache_dir() -> Path:
    env = os.environ.get(CACHE_ENV)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "vlfly" / "embeddings"


def file_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass(frozen=True)
class CacheStats:
    hits: int
    misses: int


class EmbeddingCache:
    """Per-model folders of `.npy` vectors keyed by content hash."""

    def __init__(self, cache_dir: str | Path | None = None) -> None:
        self.cache_dir = Path(cache_dir).expanduser() if cache_dir else default_cache_dir()

    def model_dir(self, model_id: str) -> Path:
        folder = self.cache_dir / hashlib.sha256(model_id.encode()).hexdigest()[:16]
        if not (folder / "model.json").exists():
            folder.mkdir(parents=True, exist_ok=True)
            self._atomic_write(folder / "model.json", json.dumps({"model_id": model_id}).encode())
        return folder

    def get(self, model_id: str, key: str, dim: int | None = None) -> np.ndarray | None:
        path = self.model_dir(model_id) / f"{key}.npy"
        try:
            array = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as error:
            log.warning("embedding cache entry %s unreadable (%s); recomputing", path, error)
            return None
        if array.dtype != np.float32 or (dim is not None and array.shape[-1] != dim):
            return None
        return array

    def put(self, model_id: str, key: str, array: np.ndarray) -> None:
        folder = self.model_dir(model_id)
        with tempfile.NamedTemporaryFile(dir=folder, suffix=".tmp", delete=False) as handle:
            np.save(handle, np.asarray(array, dtype=np.float32), allow_pickle=False)
            temp = Path(handle.name)
        os.replace(temp, folder / f"{key}.npy")

    def embed_files(
        self,
        model_id: str,
        paths: Sequence[Path],
        compute: Callable[[list[Path]], np.ndarray],
        batch_size: int = 16,
    ) -> tuple[np.ndarray, CacheStats]:
        """(N, D) embeddings for `paths`, computing only the files whose content is new."""
        digests = [file_digest(path) for path in paths]
        rows: dict[str, np.ndarray] = {}
        for digest in dict.fromkeys(digests):
            cached = self.get(model_id, digest)
            if cached is not None and cached.ndim == 1:
                rows[digest] = cached
        missing = [(p, d) for p, d in zip(paths, digests, strict=True) if d not in rows]
        unique_missing = list({d: p for p, d in missing}.items())
        dims = {row.shape[0] for row in rows.values()}
        for start in range(0, len(unique_missing), batch_size):
            batch = unique_missing[start : start + batch_size]
            vectors = np.asarray(compute([p for _, p in batch]), dtype=np.float32)
            for (digest, _), vector in zip(batch, vectors, strict=True):
                rows[digest] = vector
                self.put(model_id, digest, vector)
            dims.add(vectors.shape[1])
        if len(dims) > 1:
            raise ValueError(f"cached embeddings for {model_id} disagree in dimension: {dims}")
        hits = len(paths) - len(missing)
        matrix = np.stack([rows[d] for d in digests]) if paths else np.zeros((0, 0), np.float32)
        return matrix, CacheStats(hits=hits, misses=len(missing))

    @staticmethod
    def _atomic_write(path: Path, data: bytes) -> None:
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as handle:
            handle.write(data)
            temp = Path(handle.name)
        os.replace(temp, path)
