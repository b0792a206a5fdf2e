"""The wire contract tells the truth to a client built from protocol/ alone (issue 18, item 4).

Each test pins one statement of the exported schema or of the examples against what the services
really do, so that a client written from protocol/schema/ and protocol/vectors/ alone works.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError

from protocol import export, student
from protocol.common import Image, NDArray
from protocol.examples import examples
from protocol.limits import MAX_BATCH

SCHEMAS = {p.stem: json.loads(p.read_text()) for p in export.SCHEMA_DIR.glob("*.json") if p.stem != "index"}
INDEX = json.loads((export.SCHEMA_DIR / "index.json").read_text())
EX = examples()


def contract_draw(p: np.ndarray, safe: np.ndarray, temperature: float, draw: float) -> int:
    """One action by the draw rule as protocol/student.py words it, written from the words alone."""
    if not safe.any():
        return 0
    p = np.where(safe, p, 0.0)
    p = p / p.sum()
    if temperature == 0:
        return int(np.argmax(np.where(safe, p, -1.0)))
    w = np.where(p > 0, p ** (1.0 / temperature), 0.0)
    cum = np.cumsum(w)
    exceeding = np.flatnonzero(cum > draw * cum[-1])
    return int(exceeding[0]) if len(exceeding) else int(np.flatnonzero(w)[-1])


# -- item 1: the descriptor's length -----------------------------------------------------------

def test_the_kd_sample_descriptor_has_as_many_values_as_the_default_lmd_classifier_gives_its_workspace():
    from services.embedding.places import PlaceGrid
    from services.embedding.train_lmd import Config, lmd_grid
    from services.sim.workspaces import load_workspace

    config = Config()
    grid = lmd_grid(config, PlaceGrid.from_workspace(load_workspace(EX["KdSample"].workspace)))
    assert EX["KdSample"].lmd.shape == [grid.n_cells * config.frame_bins]


def test_the_contract_states_every_descriptor_length_the_default_lmd_classifier_can_have():
    from services.embedding.train_lmd import Config

    config = Config()
    lengths = {50 * kx * ky * config.frame_bins for kx in range(1, config.max_split + 1) for ky in range(1, config.max_split + 1)}
    described = SCHEMAS["KdSample"]["properties"]["lmd"]["description"]
    assert all(f"{n:,}" in described for n in lengths), (sorted(lengths), described)
    assert f"{config.cell_max_m} m" in described and f"{config.max_split} x {config.max_split}" in described


# -- item 2: schema_version --------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_every_message_schema_requires_schema_version_as_the_decoder_does(name):
    # decode() refuses a message without it (bad_request): the schema must not offer a default
    schema = SCHEMAS[name]
    assert "schema_version" in schema["required"]
    assert "default" not in schema["properties"]["schema_version"]
    assert schema["properties"]["schema_version"]["const"] == INDEX["schema_version"]


# -- items 3 and 4: the student's temperature and draw rule -------------------------------------

def test_the_default_temperature_is_stated_in_the_contract_and_is_the_one_the_student_uses():
    from services.student import mlp

    assert mlp.ACT_TEMPERATURE is student.ACT_TEMPERATURE
    described = SCHEMAS["StudentActRequest"]["properties"]["temperature"]["description"]
    assert str(student.ACT_TEMPERATURE) in described and "ACT_TEMPERATURE" not in described


def test_the_draw_rule_as_the_contract_words_it_is_the_students_act():
    from services.student.mlp import act

    rng = np.random.default_rng(18)
    n = 2000
    p = rng.dirichlet(np.full(13, 0.3), size=n).astype(np.float32)
    safe = rng.random((n, 13)) < 0.7
    draws = rng.random(n)
    for temperature in (0.0, 0.2, 1.0, 3.0):
        got, _ = act(p, safe, temperature, draws if temperature > 0 else None)
        want = [contract_draw(p[i].astype(np.float64), safe[i], temperature, draws[i]) for i in range(n)]
        assert got.tolist() == want, temperature


def test_the_draw_rule_says_the_cumulative_sum_runs_over_the_tempered_weights():
    # over p itself the same draws choose other actions at T = 0.2: the words must say which
    assert "runs over p^(1/T), not over p" in " ".join(SCHEMAS["StudentActRequest"]["description"].split())


# -- item 5: example replies agree with their requests ------------------------------------------

def test_the_student_example_reply_is_what_a_student_answers_to_the_example_request():
    req, rep = EX["StudentActRequest"], EX["StudentActReply"]
    safe, probs, draws = req.safe.to_numpy(), rep.probs.to_numpy().astype(np.float64), req.draws.to_numpy()
    assert probs.shape == safe.shape and len(rep.actions) == len(safe)
    assert np.allclose(probs.sum(axis=1), 1.0, atol=1e-6)
    assert np.all(probs[~safe] == 0)
    for i, a in enumerate(rep.actions):
        assert safe[i, a]
        assert a == contract_draw(probs[i], safe[i], req.temperature, draws[i])


def test_the_teacher_example_replies_rank_and_act_over_the_requests_safe_actions():
    safe = EX["RanksRequest"].safe.to_numpy()
    q, ranks, targets = (EX["RanksReply"].q.to_numpy(), EX["RanksReply"].ranks.to_numpy(),
                         EX["RanksReply"].targets.to_numpy())
    assert np.all((ranks == 0) == ~safe)
    for row in range(len(safe)):
        by_q = sorted(np.flatnonzero(safe[row]), key=lambda a: -q[row, a])
        assert ranks[row, by_q].tolist() == list(range(1, len(by_q) + 1))
    want = np.where(ranks > 0, 1.0 / np.maximum(ranks, 1), 0.0)
    assert np.allclose(targets, want / want.sum(axis=1, keepdims=True), atol=1e-6)
    assert EX["ActReply"].actions == [int(np.argmax(np.where(safe[r], q[r], -np.inf))) for r in range(len(safe))]


def test_the_example_embeddings_are_reciprocal_rank_embeddings_whose_top1_is_their_largest_value():
    for name in ("FpvEmbedReply", "LmdEmbedReply"):
        reply = EX[name]
        rre = reply.rre.to_numpy()
        assert np.allclose(rre.sum(axis=1), 1.0, atol=1e-6), name
        assert (rre > 0).sum(axis=1).tolist() == [reply.k] * len(rre), name
        assert reply.top1 == np.argmax(rre, axis=1).tolist(), name


def test_the_example_kd_sample_is_a_distribution_over_its_safe_actions_shifted_by_its_phi():
    s = EX["KdSample"]
    target, safe = s.target.to_numpy(), s.safe.to_numpy()
    assert np.isclose(target.sum(), 1.0, atol=1e-6) and np.all(target[~safe] == 0)
    assert np.isclose(s.lmd.to_numpy().sum(), 1.0, atol=1e-6)
    assert s.shift == round(s.phi_deg / 30) % 12


# -- item 6: an image has exactly one body -----------------------------------------------------

RAW = NDArray.of(np.zeros((2, 2, 3), dtype=np.uint8))


@pytest.mark.parametrize("fields", [{"format": "raw", "array": RAW, "png": b"\x89PNG"}, {"format": "raw"},
                                    {"format": "png", "array": RAW, "png": b"\x89PNG"}, {"format": "png"}],
                         ids=["raw with both", "raw with none", "png with both", "png with none"])
def test_an_image_with_both_bodies_or_none_is_refused(fields):
    with pytest.raises(ValidationError):
        Image(**fields)


def test_the_image_schema_says_exactly_one_body_the_one_its_format_names():
    image = SCHEMAS["StudentActRequest"]["$defs"]["Image"]
    (one_of,) = image["allOf"]
    bodies = {b["properties"]["format"]["const"]: b for b in one_of["oneOf"]}
    assert bodies["raw"]["required"] == ["array"] and bodies["raw"]["properties"]["png"] == {"type": "null"}
    assert bodies["png"]["required"] == ["png"] and bodies["png"]["properties"]["array"] == {"type": "null"}


# -- item 7: batch size and liveliness, in the index a foreign student reads --------------------

def test_the_student_endpoint_says_how_many_maps_a_request_carries_and_which_token_to_declare():
    doc = next(e["doc"] for e in INDEX["endpoints"] if e["key"].endswith("/student/{name}/{workspace}/act"))
    assert f"1 to {MAX_BATCH} local maps" in doc and "alive/student/{name}" in doc
    assert f"1 <= N <= {MAX_BATCH}" in SCHEMAS["StudentActRequest"]["properties"]["safe"]["description"]


# -- item 8: a page past the end ----------------------------------------------------------------

def test_the_data_set_contract_says_what_a_page_past_the_end_answers():
    # the behaviour: tests/mesh/test_distill_service.py test_an_offset_past_the_end_gives_no_samples...
    reply = SCHEMAS["DatasetReply"]["properties"]
    assert "past the end" in reply["next_offset"]["description"] and "past the end" in reply["samples"]["description"]
    assert "past the end" in SCHEMAS["DatasetRequest"]["properties"]["offset"]["description"]


# -- item 9: no stale text in what is exported ---------------------------------------------------

@pytest.mark.parametrize("stale", ["50-dim", "(50,)", "argmax", "ACT_TEMPERATURE"])
def test_the_exported_contract_has_no_stale_descriptor_length_or_student_rule(stale):
    for path in sorted(export.SCHEMA_DIR.glob("*.json")):
        assert stale not in path.read_text(), path.name
