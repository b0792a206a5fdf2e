"""Artefacts a service reads from disk on first use and again whenever their file changes, so that
a model trained while the service runs is served without a restart."""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable
from pathlib import Path
from typing import Generic, TypeVar

from services.core.atomic import file_version

V = TypeVar("V")


class FileCache(Generic[V]):
    """``get(key, path, load)``: the value ``load(path)`` gave for the file as it is now.

    A file counts as changed when its inode, mtime (ns) or size does (``write_atomic`` replaces the
    inode). ``FileNotFoundError`` and whatever ``load`` raises pass through, and nothing is cached
    then, so that the caller answers its own error and the next request tries again. Loads are
    serialised by one lock (a service's endpoints may ask at once).
    """

    def __init__(self) -> None:
        self._hits: dict[Hashable, tuple[tuple[int, int, int], V]] = {}
        self._lock = threading.Lock()
        self._announced: set[Hashable] = set()

    def get(self, key: Hashable, path: str | Path, load: Callable[[Path], V]) -> V:
        with self._lock:
            version = file_version(path)
            hit = self._hits.get(key)
            if hit is not None and hit[0] == version:
                return hit[1]
            value = load(Path(path))
            self._hits[key] = (version, value)
            return value

    def first_time(self, name: Hashable) -> bool:
        """True the first time ``name`` is asked about (to announce a new workspace once)."""
        with self._lock:
            if name in self._announced:
                return False
            self._announced.add(name)
            return True
