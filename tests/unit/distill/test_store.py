"""The sample store (services/distill/store.py): saved and loaded whole, one sample per
(episode, step), atomic saves, named errors for a corrupt file or another workspace's."""

from __future__ import annotations

import os
from collections import Counter

import numpy as np
import pytest

from services.distill.store import KdStore, StoreError, store_path

WS = "apartment"


def _filled_store(n: int = 5, seed: int = 0) -> KdStore:
    rng = np.random.default_rng(seed)
    st = KdStore(workspace=WS, meta={"rounds": 2, "teacher_queries": 17, "config": {"seed": seed}})
    for i in range(n):
        st.add(f"kd-{seed}-{i // 2}", i % 2, rng.random(50), float(rng.uniform(0, 360)), rng.random(13), rng.random(13) < 0.5)
    return st


def test_a_store_saved_and_loaded_holds_the_same_samples_ids_and_meta(tmp_path):
    st = _filled_store()
    path = store_path(tmp_path, WS)
    st.save(path)
    back = KdStore.load(path, WS)
    assert back.ids() == st.ids() and back.meta == st.meta
    for k, v in st.arrays().items():
        np.testing.assert_array_equal(back.arrays()[k], v, err_msg=k)
        assert back.arrays()[k].dtype == v.dtype, k


def test_open_gives_an_empty_store_where_there_is_none(tmp_path):
    st = KdStore.open(tmp_path, WS)
    assert len(st) == 0 and st.workspace == WS and st.meta == {}


def test_a_sample_whose_id_is_there_is_not_added_twice(tmp_path):
    st = _filled_store()
    n = len(st)
    assert st.add("kd-0-0", 1, np.zeros(50), 0.0, np.zeros(13), np.zeros(13, bool)) is False
    assert len(st) == n and Counter(st.ids())["kd-0-0/1"] == 1
    st.save(store_path(tmp_path, WS))
    back = KdStore.load(store_path(tmp_path, WS), WS)
    assert back.add("kd-0-0", 1, np.zeros(50), 0.0, np.zeros(13), np.zeros(13, bool)) is False
    assert back.add("kd-0-9", 0, np.zeros(50), 0.0, np.zeros(13), np.zeros(13, bool)) is True


def test_a_corrupt_store_file_raises_store_error(tmp_path):
    path = store_path(tmp_path, WS)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(StoreError):
        KdStore.load(path, WS)


def test_a_store_of_another_workspace_raises_store_error(tmp_path):
    path = store_path(tmp_path, "office")
    _filled_store().save(path)
    with pytest.raises(StoreError):
        KdStore.load(path, "office")


def test_saving_a_store_leaves_no_temp_file(tmp_path):
    path = store_path(tmp_path, WS)
    _filled_store(3).save(path)
    _filled_store(7).save(path)
    assert os.listdir(path.parent) == [path.name]
    assert len(KdStore.load(path, WS)) == 7


def test_a_save_that_fails_keeps_the_old_file_and_leaves_no_temp_file(tmp_path, monkeypatch):
    path = store_path(tmp_path, WS)
    _filled_store(3).save(path)
    before = path.read_bytes()

    def half_written(f, **_arrays):
        f.write(b"PK\x03\x04 half")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", half_written)
    with pytest.raises(OSError):
        _filled_store(7).save(path)
    assert path.read_bytes() == before
    assert os.listdir(path.parent) == [path.name]
