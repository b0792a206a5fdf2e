"""The embedding service and its training job through a real router on loopback."""

from __future__ import annotations

import numpy as np
import pytest

from protocol import keys
from protocol.common import ErrorCode, Image, NDArray
from protocol.embedding import (
    FpvEmbedReply,
    FpvEmbedRequest,
    LmdEmbedReply,
    LmdEmbedRequest,
)
from services.embedding import jobs, train_fpv, train_lmd
from services.embedding.service import Embedder, serve_embedder
from services.mesh.config import open_session
from services.mesh.runtime import RemoteError, Service, call
from services.sim import localmap, render
from services.sim.service import Simulator, host
from services.sim.workspaces import load_workspace

WS = "apartment"
TINY = dict(epochs=1, per_class=1, val_per_class=1, threads=1)


@pytest.fixture
def mesh(router, mesh_cfg, tmp_path):
    sim = Simulator({WS: host(load_workspace(WS), cache_dir=None)})
    sim_svc = Service(open_session(mesh_cfg), "sim", prefix=mesh_cfg.prefix)
    sim_svc.serve(keys.SIM_INFO, sim.info, workspace=WS)
    sim_svc.serve(keys.SIM_RENDER, sim.render, workspace=WS)
    sim_svc.ready()
    emb_svc = Service(open_session(mesh_cfg), "embedding", prefix=mesh_cfg.prefix)
    emb = Embedder(tmp_path)
    serve_embedder(emb_svc, emb)
    session = open_session(mesh_cfg)
    yield session, tmp_path
    session.close()
    emb_svc.close()
    sim_svc.close()


def _images(kind: str, n: int = 3) -> Image:
    ws = load_workspace(WS)
    poses = np.array([[2.0 + 0.5 * i, 2.0, 30.0 * i] for i in range(n)])
    arr = render.render_fpv(ws, poses) if kind == "fpv" else localmap.render_local_map(ws, poses)
    return Image(format="raw", array=NDArray.of(arr))


def test_embedding_without_a_model_is_not_ready_naming_the_train_command(mesh, mesh_cfg):
    session, _ = mesh
    with pytest.raises(RemoteError) as info:
        call(session, keys.EMBED_FPV.key(mesh_cfg.prefix, workspace=WS), FpvEmbedRequest(images=_images("fpv")), FpvEmbedReply)
    assert info.value.code == ErrorCode.not_ready
    assert f"lmdpgn train embedding --workspace {WS}" in str(info.value)


def test_training_through_the_mesh_writes_models_the_service_then_serves(mesh, mesh_cfg):
    session, data_dir = mesh
    fpv = train_fpv.Config(workspace=WS, data_dir=str(data_dir), **TINY)
    lmd = lmd_config = train_lmd.Config(workspace=WS, data_dir=str(data_dir), **TINY)
    result = jobs.train_embedding(session, fpv, lmd, mesh_cfg.prefix)
    for k in ("fpv_top1", "fpv_cell_top1", "lmd_top1", "train_seconds"):
        assert 0.0 <= result[k] <= (1.0 if k != "train_seconds" else 1e6)
    fpv = call(session, keys.EMBED_FPV.key(mesh_cfg.prefix, workspace=WS), FpvEmbedRequest(images=_images("fpv"), k=5), FpvEmbedReply)
    rre = fpv.rre.to_numpy()
    assert rre.shape == (3, 600) and np.allclose(rre.sum(axis=1), 1.0, atol=1e-5)
    assert ((rre > 0).sum(axis=1) == 5).all()
    lmd = call(session, keys.EMBED_LMD.key(mesh_cfg.prefix, workspace=WS), LmdEmbedRequest(maps=_images("lmd")), LmdEmbedReply)
    assert lmd.rre.to_numpy().shape == (3, 50 * lmd_config.frame_bins) and len(lmd.phi_deg) == 3


def test_training_only_the_lmd_leaves_the_fpv_artefact_as_it_was(mesh, mesh_cfg):
    session, data_dir = mesh
    fpv_file = data_dir / "models" / WS / "fpv.pt"
    fpv_file.parent.mkdir(parents=True)
    fpv_file.write_bytes(b"the measured FPV classifier")
    fpv = train_fpv.Config(workspace=WS, data_dir=str(data_dir), **TINY)
    lmd = train_lmd.Config(workspace=WS, data_dir=str(data_dir), **TINY)
    result = jobs.train_embedding(session, fpv, lmd, mesh_cfg.prefix, only="lmd")
    assert "lmd_top1" in result and "fpv_top1" not in result
    assert fpv_file.read_bytes() == b"the measured FPV classifier" and (data_dir / "models" / WS / "lmd.pt").is_file()


def test_a_corrupt_model_file_is_not_ready_and_the_service_keeps_serving(mesh, mesh_cfg):
    session, data_dir = mesh
    bad = data_dir / "models" / WS / "lmd.pt"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"not a model")
    key = keys.EMBED_LMD.key(mesh_cfg.prefix, workspace=WS)
    with pytest.raises(RemoteError) as info:
        call(session, key, LmdEmbedRequest(maps=_images("lmd")), LmdEmbedReply)
    assert info.value.code == ErrorCode.not_ready and "corrupt" in str(info.value)
    with pytest.raises(RemoteError) as again:  # still answering
        call(session, key, LmdEmbedRequest(maps=_images("lmd")), LmdEmbedReply)
    assert again.value.code == ErrorCode.not_ready


def test_invariance_measures_the_served_frame_beside_the_papers_entropy(mesh, mesh_cfg):
    from services.embedding import artefacts, lmd

    session, data_dir = mesh
    fpv = train_fpv.Config(workspace=WS, data_dir=str(data_dir), **TINY)
    learned = train_lmd.Config(workspace=WS, data_dir=str(data_dir), criterion="walls_compass", compass_maps=100,
                               compass_epochs=1, **TINY)
    jobs.train_embedding(session, fpv, learned, mesh_cfg.prefix, only="lmd")
    art = artefacts.load_artefact(data_dir / "models" / WS / "lmd.pt", WS, "lmd")
    maps = _images("lmd", 5).array.to_numpy()
    served = jobs.served_phi(session, WS, mesh_cfg.prefix)(maps)
    np.testing.assert_allclose(served, lmd.find_phi(maps, art.region, art.model.lmd_compass))
    r = jobs.invariance(session, WS, 6, False, 0, mesh_cfg.prefix)
    assert r["model"] == art.meta["run_name"] and r["baseline"]["criterion"] == "entropy"
    fields = {"places", "agree_rate", "within_tol_rate", "move_0_25_within_15", "move_0_5_median_deg"}
    assert fields <= set(r) and fields <= set(r["baseline"]) and r["places"] == 6
