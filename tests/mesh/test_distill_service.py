"""The transfer module's data set on the mesh (``kd/{ws}/dataset``, services/distill/service.py)
through a real router on loopback, over a ``KdStore`` written to the test's data folder; and the
student's ``fetch_dataset`` (services/student/jobs.py) over it.

The stores hold samples of a few places (descriptors alike within a place), so that the merged data
set is smaller than the raw one; what each page must hold is computed here from the store and
``merge`` (the merged set's rule is tested in tests/unit/distill/test_merge.py).

One router serves the module; each test has its own key prefix, service and data folder.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from protocol import keys
from protocol.actions import shift_steps
from protocol.common import ErrorCode
from protocol.distill import DatasetReply, DatasetRequest
from protocol.mesh import HealthRequest
from services.distill.merge import merge
from services.distill.service import Datasets, serve_datasets
from services.distill.store import KdStore, store_path
from services.mesh.config import open_session
from services.mesh.runtime import NoReply, RemoteError, Service, ask, call, wait_for
from services.student import jobs
from tests.mesh.conftest import one_router_per_module

WS = "apartment"


mesh_cfg, router = one_router_per_module("distill")


@pytest.fixture
def service(router, client, mesh_cfg, tmp_path):
    """The distill service's Datasets over tmp_path, on the test's mesh."""
    svc = Service(open_session(mesh_cfg), "distill", prefix=mesh_cfg.prefix)
    serve_datasets(svc, Datasets(tmp_path))
    wait_for(client, ["distill"], timeout=30.0, prefix=mesh_cfg.prefix)
    yield svc
    svc.close()


def write_store(data_dir, n: int, seed: int = 0, places: int = 6, workspace: str = WS) -> KdStore:
    """A store of ``n`` raw samples of ``places`` places, ids ``kd-{seed}-{k}/{step}``, written atomically."""
    rng = np.random.default_rng(seed)
    base = np.zeros((places, 50), np.float32)
    for p in range(places):
        base[p, rng.choice(50, 5, replace=False)] = 1.0 / np.arange(1, 6)
    st = KdStore(workspace=workspace, meta={"rounds": 1})
    for i in range(n):
        lmd = base[rng.integers(places)] + rng.normal(0, 0.002, 50).astype(np.float32)
        t = rng.random(13).astype(np.float32)
        st.add(f"kd-{seed}-{i // 4}", i % 4, lmd, float(rng.uniform(-180, 540)), t / t.sum(), rng.random(13) < 0.6)
    st.save(store_path(data_dir, workspace))
    return st


def expected(st: KdStore, merged: bool) -> list[dict]:
    a = st.arrays()
    ids = st.ids()
    if not merged:
        return [dict(id=ids[i], lmd=a["lmd"][i], phi=a["phi"][i], target=a["target"][i], safe=a["safe"][i], merged=1)
                for i in range(len(st))]
    m = merge(a["lmd"], a["target"], a["safe"])
    first = [int(np.flatnonzero(m.members == g)[0]) for g in range(len(m.merged))]
    return [dict(id=ids[f], lmd=m.lmd[g], phi=a["phi"][f], target=m.target[g], safe=m.safe[g], merged=int(m.merged[g]))
            for g, f in enumerate(first)]


def dataset(client, mesh_cfg, workspace: str = WS, **req) -> DatasetReply:
    return ask(client, keys.KD_DATASET, DatasetRequest(**req), timeout=30.0, prefix=mesh_cfg.prefix, workspace=workspace)


def page_through(client, mesh_cfg, merged: bool, limit: int) -> tuple[list, list[DatasetReply]]:
    samples, pages, offset = [], [], 0
    while True:
        page = dataset(client, mesh_cfg, offset=offset, limit=limit, merged=merged)
        pages.append((offset, page))
        samples.extend(page.samples)
        if page.next_offset is None:
            return samples, pages
        assert page.next_offset > offset and len(pages) < 100
        offset = page.next_offset


def _assert_samples_are(samples, want: list[dict]):
    assert [f"{s.episode}/{s.step}" for s in samples] == [w["id"] for w in want]
    for s, w in zip(samples, want):
        assert s.workspace == WS and s.merged == w["merged"]
        np.testing.assert_array_equal(s.lmd.to_numpy(), w["lmd"])
        np.testing.assert_allclose(s.target.to_numpy(), w["target"], rtol=1e-6)
        np.testing.assert_array_equal(s.safe.to_numpy(), w["safe"])
        assert s.phi_deg == w["phi"] and s.shift == int(shift_steps(w["phi"]))


@pytest.mark.parametrize("merged", [False, True], ids=["raw", "merged"])
def test_paging_through_the_data_set_gives_every_sample_once_in_order(service, client, mesh_cfg, tmp_path, merged):
    st = write_store(tmp_path, 45)
    want = expected(st, merged)
    samples, pages = page_through(client, mesh_cfg, merged, limit=7)
    _assert_samples_are(samples, want)
    assert len(pages) == -(-len(want) // 7)


@pytest.mark.parametrize("merged", [False, True], ids=["raw", "merged"])
def test_every_page_says_the_total_and_the_next_offset_consistently(service, client, mesh_cfg, tmp_path, merged):
    st = write_store(tmp_path, 45)
    n = len(expected(st, merged))
    _, pages = page_through(client, mesh_cfg, merged, limit=7)
    for offset, page in pages:
        assert page.total == n
        assert len(page.samples) == min(7, n - offset)
        assert page.next_offset == (offset + 7 if offset + 7 < n else None)


def test_the_merged_data_set_is_smaller_and_its_counts_sum_to_the_raw_count(service, client, mesh_cfg, tmp_path):
    write_store(tmp_path, 45, places=6)
    raw = dataset(client, mesh_cfg, limit=4096, merged=False)
    merged = dataset(client, mesh_cfg, limit=4096, merged=True)
    assert raw.total == 45 and 6 <= merged.total < 45
    assert sum(s.merged for s in merged.samples) == raw.total
    assert all(s.merged == 1 for s in raw.samples)


def test_an_offset_past_the_end_gives_no_samples_and_no_next_offset(service, client, mesh_cfg, tmp_path):
    write_store(tmp_path, 10)
    page = dataset(client, mesh_cfg, offset=10, limit=5, merged=False)
    assert page.samples == [] and page.total == 10 and page.next_offset is None
    page = dataset(client, mesh_cfg, offset=1000, limit=5, merged=False)
    assert page.samples == [] and page.total == 10 and page.next_offset is None


def test_a_workspace_without_data_is_not_ready_naming_lmdpgn_distill(service, client, mesh_cfg):
    with pytest.raises(RemoteError) as info:
        dataset(client, mesh_cfg)
    assert info.value.code == ErrorCode.not_ready
    assert f"lmdpgn distill --workspace {WS}" in info.value.error.message


def test_a_corrupt_data_set_is_not_ready_naming_lmdpgn_distill(service, client, mesh_cfg, tmp_path):
    path = store_path(tmp_path, WS)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not a data set")
    with pytest.raises(RemoteError) as info:
        dataset(client, mesh_cfg)
    assert info.value.code == ErrorCode.not_ready
    assert f"lmdpgn distill --workspace {WS}" in info.value.error.message


def test_a_store_rewritten_while_the_service_runs_is_served_without_restart(service, client, mesh_cfg, tmp_path):
    write_store(tmp_path, 12, seed=0)
    assert dataset(client, mesh_cfg, merged=False).total == 12
    st = write_store(tmp_path, 30, seed=1)
    reply = dataset(client, mesh_cfg, limit=4096, merged=False)
    assert reply.total == 30 and [f"{s.episode}/{s.step}" for s in reply.samples] == st.ids()


def test_a_store_rewritten_within_one_file_time_tick_is_served(service, client, mesh_cfg, tmp_path):
    path = store_path(tmp_path, WS)
    write_store(tmp_path, 12, seed=0)
    assert dataset(client, mesh_cfg, merged=False).total == 12
    before = path.stat()
    write_store(tmp_path, 12, seed=2)  # as many samples; other ids
    os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns))
    reply = dataset(client, mesh_cfg, limit=4096, merged=False)
    assert reply.samples[0].episode == "kd-2-0"


def test_the_service_lists_a_workspace_in_its_health_once_it_has_served_it(service, client, mesh_cfg, tmp_path):
    health = lambda: ask(client, keys.HEALTH, HealthRequest(), timeout=10.0, prefix=mesh_cfg.prefix,  # noqa: E731
                         service="distill", instance=service.instance)
    assert health().workspaces == []
    write_store(tmp_path, 12, seed=0)
    dataset(client, mesh_cfg)
    write_store(tmp_path, 20, seed=1)
    dataset(client, mesh_cfg)
    assert health().workspaces == [WS]


def test_a_request_outside_the_limits_is_bad_request_on_its_field(service, client, mesh_cfg, tmp_path):
    write_store(tmp_path, 5)
    key = keys.KD_DATASET.key(mesh_cfg.prefix, workspace=WS)
    with pytest.raises(RemoteError) as info:
        call(client, key, DatasetRequest.model_construct(offset=0, limit=0, merged=True), DatasetReply, timeout=10.0)
    assert (info.value.code, info.value.field) == (ErrorCode.bad_request, "limit")
    assert dataset(client, mesh_cfg).total > 0


@pytest.mark.parametrize("merged", [False, True], ids=["raw", "merged"])
def test_fetch_dataset_returns_the_stores_arrays(service, client, mesh_cfg, tmp_path, monkeypatch, merged):
    st = write_store(tmp_path, 45)
    monkeypatch.setattr(jobs, "PAGE", 8)  # several pages
    got = jobs.fetch_dataset(client, WS, merged=merged, prefix=mesh_cfg.prefix)
    want = expected(st, merged)
    assert got["ids"] == [w["id"] for w in want]
    np.testing.assert_array_equal(got["lmd"], np.stack([w["lmd"] for w in want]))
    np.testing.assert_allclose(got["target"], np.stack([w["target"] for w in want]), rtol=1e-6)
    np.testing.assert_array_equal(got["safe"], np.stack([w["safe"] for w in want]))
    np.testing.assert_array_equal(got["merged"], [w["merged"] for w in want])
    assert (got["lmd"].dtype, got["target"].dtype, got["safe"].dtype) == (np.float32, np.float32, np.bool_)


def test_an_empty_store_is_served_as_an_empty_data_set(service, client, mesh_cfg, tmp_path):
    KdStore(workspace=WS).save(store_path(tmp_path, WS))
    for merged in (False, True):
        page = dataset(client, mesh_cfg, merged=merged)
        assert page.samples == [] and page.total == 0 and page.next_offset is None


def test_fetch_dataset_of_an_empty_data_set_returns_empty_arrays(service, client, mesh_cfg, tmp_path):
    KdStore(workspace=WS).save(store_path(tmp_path, WS))
    got = jobs.fetch_dataset(client, WS, prefix=mesh_cfg.prefix)
    assert got["ids"] == [] and len(got["lmd"]) == len(got["target"]) == len(got["safe"]) == len(got["merged"]) == 0


def test_a_data_set_query_nobody_serves_names_lmdpgn_serve_distill_under_any_prefix(client, mesh_cfg, monkeypatch):
    monkeypatch.delenv("LMDPGN_PREFIX", raising=False)
    assert len(mesh_cfg.prefix) != len("lmdpgn")
    with pytest.raises(NoReply) as info:
        dataset(client, mesh_cfg)
    assert "lmdpgn serve distill" in str(info.value)
