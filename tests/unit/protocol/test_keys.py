"""Key expressions: built from the prefix and validated parameters, parsed back."""

from __future__ import annotations

import pytest

from protocol import keys


@pytest.mark.parametrize("bad", ["a/b", "*", "**", "a$b", "x?y", "a#", "", "..", "with space"])
def test_parameters_cannot_smuggle_wildcards_or_separators(bad):
    with pytest.raises(ValueError, match="cannot go into a key expression"):
        keys.SIM_STEP.key(workspace=bad)


def test_key_uses_the_default_prefix(monkeypatch):
    monkeypatch.delenv("LMDPGN_PREFIX", raising=False)
    assert keys.TEACHER_RANKS.key(workspace="office") == "lmdpgn/teacher/office/ranks"


def test_prefix_is_overridable_by_environment(monkeypatch):
    monkeypatch.setenv("LMDPGN_PREFIX", "lab7")
    assert keys.SIM_INFO.key(workspace="house") == "lab7/sim/house/info"


def test_parse_inverts_key():
    key = keys.STUDENT_ACT.key("p", name="rust-mlp", workspace="house")
    assert keys.STUDENT_ACT.parse(key, "p") == {"name": "rust-mlp", "workspace": "house"}


def test_pattern_puts_a_star_for_missing_parameters():
    assert keys.SIM_POSE.pattern("p", workspace="a") == "p/sim/a/pose/*"


def test_missing_parameter_is_a_type_error():
    with pytest.raises(TypeError):
        keys.SIM_STEP.key()
