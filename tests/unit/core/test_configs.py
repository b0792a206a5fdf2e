"""Trainer configs on the command line (services/core/configs.py): one dataclass, one helper."""

from __future__ import annotations

import argparse

from services.core.configs import add_config_args, config_from_args, field_docs, parse_config
from services.embedding import train_fpv, train_lmd


def test_a_config_parses_from_field_flags():
    c = parse_config(train_fpv.Config, ["--epochs", "3", "--noise", "true", "--workspace", "house", "--lr", "0.01"])
    assert (c.epochs, c.noise, c.workspace, c.lr) == (3, True, "house", 0.01)
    lc = parse_config(train_lmd.Config, ["--sector-deg", "180", "--augment", "false"])
    assert lc.region.sector_deg == 180.0 and lc.augment is False


def test_two_configs_share_one_parser_under_prefixes_and_skipped_fields_come_from_the_command():
    p = argparse.ArgumentParser(allow_abbrev=False)
    add_config_args(p, train_fpv.Config, "fpv-", skip=("workspace", "data_dir"))
    add_config_args(p, train_lmd.Config, "lmd-", skip=("workspace", "data_dir"))
    a = p.parse_args(["--fpv-epochs", "2", "--lmd-epochs", "5"])
    fpv = config_from_args(train_fpv.Config, a, "fpv-", workspace="office", data_dir="d")
    lmd = config_from_args(train_lmd.Config, a, "lmd-", workspace="office", data_dir="d")
    assert (fpv.epochs, lmd.epochs, fpv.workspace, lmd.data_dir) == (2, 5, "office", "d")
    assert fpv.models_dir == lmd.models_dir == "d/models"  # the folder the embedding service reads


def test_every_flag_carries_its_field_docstring_and_default():
    docs = field_docs(train_fpv.Config)
    assert docs["epochs"].startswith("passes over the training data")
    p = argparse.ArgumentParser()
    add_config_args(p, train_fpv.Config)
    (action,) = [x for x in p._actions if x.dest == "epochs"]
    assert "passes over the training data" in action.help and "(default 12, 1..10000)" in action.help
