"""services/core/reloading.py: a value is loaded again exactly when its file is replaced."""

from __future__ import annotations

import pytest

from services.core.atomic import write_atomic
from services.core.reloading import FileCache


def _write(path, text: str) -> None:
    write_atomic(path, lambda f: f.write(text.encode()))


def test_a_file_is_loaded_once_until_it_is_replaced(tmp_path):
    path, loads = tmp_path / "m.txt", []
    cache: FileCache[str] = FileCache()
    _write(path, "one")

    def load(p):
        loads.append(p)
        return p.read_text()

    assert cache.get("ws", path, load) == "one" and cache.get("ws", path, load) == "one"
    _write(path, "two")  # same size, replaced within the same tick: a new inode all the same
    assert cache.get("ws", path, load) == "two"
    assert len(loads) == 2


def test_a_missing_or_unreadable_file_is_not_cached_and_is_tried_again(tmp_path):
    path = tmp_path / "m.txt"
    cache: FileCache[str] = FileCache()
    with pytest.raises(FileNotFoundError):
        cache.get("ws", path, lambda p: p.read_text())
    _write(path, "bad")

    def refuse(p):
        raise ValueError("unreadable")

    with pytest.raises(ValueError):
        cache.get("ws", path, refuse)
    assert cache.get("ws", path, lambda p: p.read_text()) == "bad"


def test_a_workspace_is_announced_once():
    cache: FileCache[str] = FileCache()
    assert [cache.first_time("apartment"), cache.first_time("apartment"), cache.first_time("office")] == [True, False, True]
