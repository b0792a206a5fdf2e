"""The trainers end to end with tiny budgets, the data cache, and the artefacts.

A fake render callable stands in for the simulator (the trainers only ever see the callable):
FPV images are a colour from the position plus a bar whose column follows the heading; local
maps come from a small synthetic world (as in test_lmd).
"""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from services.embedding import artefacts, compass, lmd, nets, train_fpv, train_lmd
from services.embedding.artefacts import (
    ArtefactError,
    embed_fpv,
    embed_lmd,
    load_artefact,
)
from services.embedding.dataset import build_fpv_dataset, build_lmd_dataset
from services.embedding.places import PlaceGrid, fits_from_occupancy

GRID = PlaceGrid.from_bbox((0.0, 0.0, 10.0, 5.0))
_FREE = np.ones((50, 100), dtype=bool)
_FREE[0, :] = _FREE[-1, :] = _FREE[:, 0] = _FREE[:, -1] = False
FITS = fits_from_occupancy(_FREE, (0.0, 0.0), 0.1, 0.18)


def _world() -> np.ndarray:
    """A 12 x 12 m world at 0.1 m per pixel: four rooms of flat colour, walls of random colours."""
    rng = np.random.default_rng(0)
    img = np.zeros((120, 120, 3), np.uint8)
    for q, (r0, c0) in enumerate([(0, 0), (0, 60), (60, 0), (60, 60)]):
        img[r0:r0 + 60, c0:c0 + 60] = [(200, 60, 60), (60, 160, 60), (70, 90, 200), (210, 190, 40)][q]
    wall = np.zeros((120, 120), bool)
    wall[:2] = wall[-2:] = wall[:, :2] = wall[:, -2:] = wall[59:61] = wall[:, 59:61] = True
    wall[59:61, 20:32] = wall[70:82, 59:61] = False
    img[wall] = rng.integers(30, 255, (int(wall.sum()), 3))
    return img


_WORLD = _world()


def _local_maps(poses: np.ndarray, s: int = 51) -> np.ndarray:
    """Egocentric maps (heading up, black outside the 2.5 m disk) of poses in metres."""
    c = (s - 1) / 2
    rows, cols = np.mgrid[0:s, 0:s]
    fwd, left = (c - rows).ravel(), (c - cols).ravel()
    disk = np.hypot(fwd, left) <= c + 0.5
    out = np.zeros((len(poses), s * s, 3), np.uint8)
    for k, (x, y, psi) in enumerate(poses):
        p = np.radians(psi)
        wx = np.rint(x * 10 + 10 + np.cos(p) * fwd - np.sin(p) * left).astype(int)
        wy = np.rint(y * 10 + 10 + np.sin(p) * fwd + np.cos(p) * left).astype(int)
        ok = disk & (wx >= 0) & (wx < 120) & (wy >= 0) & (wy < 120)
        out[k, ok] = _WORLD[wy[ok], wx[ok]]
    return out.reshape(len(poses), s, s, 3)


class FakeRender:
    """Counts its calls; ``render(poses, kind, *, size, noise, seed)`` as dataset.RenderFn."""

    def __init__(self):
        self.calls = 0

    def __call__(self, poses, kind, *, size, noise=False, seed=0):
        self.calls += 1
        poses = np.asarray(poses, dtype=np.float64)
        n = len(poses)
        if kind == "fpv":
            img = np.zeros((n, size, size, 3), np.uint8)
            img[..., 0] = (poses[:, 0] / 10.0 * 255).astype(np.uint8)[:, None, None]
            img[..., 1] = (poses[:, 1] / 5.0 * 255).astype(np.uint8)[:, None, None]
            col = ((poses[:, 2] % 360.0) / 360.0 * size).astype(int)
            img[np.arange(n), :, col, 2] = 255
            if noise:
                rng = np.random.default_rng(seed)
                img = np.clip(img + rng.integers(-5, 6, img.shape), 0, 255).astype(np.uint8)
            return img
        assert kind == "local_map" and size == 51
        return _local_maps(poses)


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(2)


def test_fpv_dataset_is_cached_deterministic_and_keyed(tmp_path):
    r = FakeRender()
    a = build_fpv_dataset(r, GRID, FITS, 1, 3, 32, workspace="toy", data_dir=tmp_path, batch=256)
    assert r.calls == 3  # 600 poses in requests of 256
    assert a.images.shape == (600, 32, 32, 3) and a.labels.shape == (600,) and a.empty == []
    np.testing.assert_array_equal(np.sort(a.labels), np.arange(600))
    b = build_fpv_dataset(r, GRID, FITS, 1, 3, 32, workspace="toy", data_dir=tmp_path)
    assert r.calls == 3  # from the cache
    np.testing.assert_array_equal(a.images, b.images)
    np.testing.assert_array_equal(a.poses, b.poses)
    c = build_fpv_dataset(r, GRID, FITS, 1, 3, 32, workspace="toy", data_dir=None)  # no cache: rendered again
    np.testing.assert_array_equal(a.poses, c.poses)
    names = sorted(os.listdir(tmp_path))
    assert names == ["toy_fpv_s32_pc1_seed3_clean.npz"]  # no temp files left behind
    build_fpv_dataset(r, GRID, FITS, 1, 3, 32, workspace="toy", data_dir=tmp_path, noise=True)
    assert "toy_fpv_s32_pc1_seed3_noise.npz" in os.listdir(tmp_path)
    # another place grid under the same name: rebuilt, not reused
    other = PlaceGrid.from_bbox((0.0, 0.0, 9.0, 5.0))
    calls = r.calls
    build_fpv_dataset(r, other, FITS, 1, 3, 32, workspace="toy", data_dir=tmp_path)
    assert r.calls > calls


def test_lmd_dataset_is_canonical(tmp_path):
    d = build_lmd_dataset(FakeRender(), GRID, FITS, 2, 0, 51, workspace="toy", data_dir=tmp_path)
    assert d.images.shape == (100, 51, 51, 3)
    np.testing.assert_array_equal(np.bincount(d.labels), np.full(50, 2))
    assert d.phi.shape == (100,) and np.all((d.phi >= 0) & (d.phi < 360))


def test_fpv_trainer_end_to_end(tmp_path):
    cfg = train_fpv.Config(workspace="toy", epochs=1, per_class=1, val_per_class=1, image_size=32, width=8,
                           data_dir=str(tmp_path), rre_k=7)
    m = train_fpv.train(cfg, FakeRender(), GRID, FITS)
    for key in ("fpv_top1", "fpv_cell_top1", "train_seconds"):
        assert 0.0 <= m[key] and np.isfinite(m[key])
    art = load_artefact(m["artefact"], "toy", "fpv")
    assert art.meta["rre_k"] == 7 and art.meta["input_size"] == 32 and art.grid == GRID
    assert art.meta["metrics"]["fpv_top1"] == m["fpv_top1"]
    imgs = FakeRender()(np.array([[1.0, 1.0, 0.0], [5.0, 2.0, 90.0]]), "fpv", size=48)  # resized to 32
    rre, top1 = embed_fpv(art.model, imgs, 7)
    assert rre.shape == (2, 600) and top1.shape == (2,)
    np.testing.assert_allclose(rre.sum(axis=1), 1.0, rtol=1e-5)
    assert np.all((rre > 0).sum(axis=1) == 7)
    assert np.all(np.argmax(rre, axis=1) == top1)
    assert [p for p in os.listdir(tmp_path / "models" / "toy") if p.endswith(".tmp")] == []


def test_lmd_trainer_end_to_end(tmp_path):
    cfg = train_lmd.Config(workspace="toy", epochs=1, per_class=2, val_per_class=1,
                           data_dir=str(tmp_path))
    m = train_lmd.train(cfg, FakeRender(), GRID, FITS)
    assert 0.0 <= m["lmd_top1"] <= 1.0 and m["train_seconds"] > 0
    art = load_artefact(m["artefact"], "toy", "lmd")
    assert art.region == cfg.region
    maps = FakeRender()(np.array([[2.0, 2.0, 10.0], [7.0, 3.0, 200.0]]), "local_map", size=51)
    phi, rre, top1 = embed_lmd(art.model, maps, 5)
    classes = 50 * cfg.frame_bins  # every cell split by the direction of the canonical axis
    assert phi.shape == (2,) and rre.shape == (2, classes) and top1.shape == (2,)
    np.testing.assert_allclose(rre.sum(axis=1), 1.0, rtol=1e-5)
    assert [a.shape for a in embed_lmd(art.model, np.zeros((0, 51, 51, 3), np.uint8), 5)] == [(0,), (0, classes), (0,)]


def test_a_learned_frame_is_trained_first_stored_in_the_artefact_and_served_from_it(tmp_path):
    cfg = train_lmd.Config(workspace="toy", epochs=1, per_class=2, val_per_class=1, data_dir=str(tmp_path),
                           criterion="walls_compass", compass_maps=200, compass_epochs=1)
    m = train_lmd.train(cfg, FakeRender(), GRID, FITS)
    assert 0.0 <= m["compass_val_accuracy"] <= 1.0
    art = load_artefact(m["artefact"], "toy", "lmd")
    assert art.region.criterion == "walls_compass" and art.meta["compass"]["maps"] == 200
    maps = FakeRender()(np.array([[2.0, 2.0, 10.0], [7.0, 3.0, 200.0], [4.0, 1.5, 300.0]]), "local_map", size=51)
    phi, _, _ = embed_lmd(art.model, maps, 5)
    np.testing.assert_allclose(phi, lmd.find_phi(maps, art.region, art.model.lmd_compass))
    a0, strength = lmd.wall_axis(maps)
    seen = strength > 0  # a map of one flat room has no wall axis (the entropy decides there)
    assert seen.sum() >= 2 and np.allclose(np.abs((phi - a0 + 45.0) % 90.0 - 45.0)[seen], 0.0, atol=1e-6)
    # the classifier's maps were canonicalised by that compass, and cached under its fingerprint
    assert any(f"_c{art.meta['compass']['fingerprint']}" in p for p in os.listdir(tmp_path))


def test_an_artefact_of_a_learned_frame_without_its_compass_is_refused(tmp_path):
    model = nets.build("small", 50, 51, "lmd", width=8)
    meta = {"kind": "lmd", "workspace": "toy", "backbone": "small", "net_kwargs": {"width": 8}, "n_classes": 50,
            "input_size": 51, "place_grid": GRID.to_dict(), "rre_k": 5,
            "lmd_region": lmd.ReferenceRegion(criterion="walls_compass").to_dict()}
    path = artefacts.save_artefact(tmp_path / "toy" / "lmd.pt", model, meta)
    with pytest.raises(ArtefactError, match="carries no compass"):
        load_artefact(path, "toy")
    wrong = {k: v[..., :1] if v.ndim else v for k, v in compass.build_compass(51).state_dict().items()}
    path = artefacts.save_artefact(tmp_path / "toy" / "lmd.pt", model, meta, extra={"compass_state_dict": wrong})
    with pytest.raises(ArtefactError, match="compass that does not fit"):
        load_artefact(path, "toy")


def test_the_criterion_flag_offers_exactly_the_criteria_of_lmd():
    import typing

    assert typing.get_args(typing.get_type_hints(train_lmd.Config)["criterion"]) == lmd.CRITERIA


def test_artefact_errors(tmp_path):
    model = nets.build("small", 50, 51, "lmd", width=8)
    meta = {"kind": "lmd", "workspace": "toy", "backbone": "small", "net_kwargs": {"width": 8}, "n_classes": 50,
            "input_size": 51, "place_grid": GRID.to_dict(), "rre_k": 5}
    path = artefacts.save_artefact(tmp_path / "toy" / "lmd.pt", model, meta)
    assert load_artefact(path, "toy").meta["schema_version"] >= 1
    with pytest.raises(ArtefactError, match="does not exist"):
        load_artefact(tmp_path / "nope.pt", "toy")
    with pytest.raises(ArtefactError, match="workspace 'toy', not 'office'"):
        load_artefact(path, "office")
    with pytest.raises(ArtefactError, match="not 'fpv'"):
        load_artefact(path, "toy", "fpv")
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ArtefactError, match="corrupt"):
        load_artefact(bad, "toy")
    blob = torch.load(path, weights_only=True)
    blob["meta"]["schema_version"] = 999
    old = tmp_path / "old.pt"
    torch.save(blob, old)
    with pytest.raises(ArtefactError, match="schema version 999"):
        load_artefact(old, "toy")
    blob["meta"]["schema_version"] = artefacts.SCHEMA_VERSION
    blob["meta"]["net_kwargs"] = {"width": 16}  # does not fit the weights
    torch.save(blob, old)
    with pytest.raises(ArtefactError, match="does not match"):
        load_artefact(old, "toy")
    with pytest.raises(ValueError):
        artefacts.save_artefact(tmp_path / "x.pt", model, {"kind": "lmd"})


def test_vgg16_same_code_path():
    m = nets.build("vgg16", 600, 224, "fpv")
    assert nets.count_parameters(m) > 100_000_000  # the paper's VGG16 (about 134 M weights + BN)
    m.eval()
    with torch.no_grad():
        out = m(nets.to_tensor(np.zeros((1, 64, 64, 3), np.uint8)))
    assert out.shape == (1, 600)
