"""Configs are the one source of defaults: every flag of `clutterbench datagen`, `train` and `eval` that
sets a config field takes its default from the dataclass, a bad value is refused the same way from the
command line and from Python, and no function grows past about eight parameters."""

from __future__ import annotations

import argparse
import ast
import dataclasses
from pathlib import Path

import pytest

from clutterbench.cli import build_parser
from clutterbench.common.configs import fields_of, flag_name
from clutterbench.datagen.episode import EpisodeConfig
from clutterbench.datagen.pipeline import GenConfig
from clutterbench.eval.report import ReportConfig
from clutterbench.eval.runner import ChecksConfig, EvalConfig
from clutterbench.eval.solver import SolverConfig
from clutterbench.zoo.train import TrainConfig

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = (GenConfig, TrainConfig, EpisodeConfig, ChecksConfig, SolverConfig, EvalConfig, ReportConfig)


def _subparsers(parser: argparse.ArgumentParser, path=()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _subparsers(sub, (*path, name))


COMMAND_CONFIGS = {"datagen": (GenConfig,), "train": (TrainConfig,),
                   "eval": (EpisodeConfig, ChecksConfig, SolverConfig, EvalConfig), "report": (ReportConfig,)}


def test_every_config_flag_takes_its_default_from_the_dataclass():
    seen = 0
    for path, p in _subparsers(build_parser()):
        if not path or path[0] not in COMMAND_CONFIGS or (path[0] == "datagen" and len(path) == 1):
            continue
        fields = {f.name: f for cls in COMMAND_CONFIGS[path[0]] for f in fields_of(cls)}
        for action in p._actions:
            f = fields.get(action.dest)
            if f is None or not action.option_strings or action.dest == "grasps" and path == ("datagen", "all"):
                continue  # `datagen all --grasps 0` skips the stage: the one flag that allows what the field does not
            seen += 1
            assert action.option_strings == ["--" + flag_name(f)], (path, action.option_strings)
            assert action.default == f.default, f"{' '.join(path)} --{flag_name(f)}: default {action.default!r}, " \
                                                f"the dataclass says {f.default!r}"
    assert seen >= 40


@pytest.mark.parametrize("cls, kw, message", [
    (GenConfig, {"train_clutters": 0}, "clutters must be a positive integer, got 0"),
    (TrainConfig, {"epochs": 0}, "epochs must be a positive integer, got 0"),
    (TrainConfig, {"val_fraction": 1.0}, "val-fraction must be in"),
    (EpisodeConfig, {"execution": "hover"}, "execution must be one of kinematic, gripper"),
    (ChecksConfig, {"direction_q": -1}, "direction-q must be a non-negative integer"),
    (SolverConfig, {"relation_threshold": 1.0}, "relation-threshold 1.0 must be a probability strictly between 0 and 1"),
    (EvalConfig, {"workers": 0}, "workers must be a positive integer"),
    (EvalConfig, {"track": "easy"}, "track must be one of all, standard, hard"),
])
def test_a_bad_value_is_refused_when_the_config_is_made(cls, kw, message):
    with pytest.raises(ValueError, match=message):
        cls(**kw)


def test_eval_flags_build_the_same_config_as_python():
    from clutterbench.common.configs import options_from

    a = build_parser().parse_args(["eval", "--scenarios", "demo", "--out", "x", "--relation-threshold", "0.7", "--max-steps", "5",
                                   "--direction-q", "3", "--workers", "2"])
    config = options_from(a, EvalConfig, episode=options_from(a, EpisodeConfig, ["max_steps", "observation", "execution"]),
                          checks=options_from(a, ChecksConfig), solver=options_from(a, SolverConfig))
    assert config == EvalConfig(episode=EpisodeConfig(max_steps=5), checks=ChecksConfig(direction_q=3),
                                solver=SolverConfig(relation_threshold=0.7), workers=2)
    assert dataclasses.asdict(config)["solver"]["relation_threshold"] == 0.7


def test_no_function_takes_more_than_about_eight_parameters():
    long = []
    for d in ("clutterbench", "datagen", "datasets", "models", "zoo", "eval"):
        for p in sorted((ROOT / d).rglob("*.py")):
            for n in ast.walk(ast.parse(p.read_text())):
                if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    a = n.args
                    names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs if x.arg not in ("self", "cls")]
                    if len(names) > 9:
                        long.append(f"{p.relative_to(ROOT)}:{n.lineno} {n.name} ({len(names)})")
    assert not long, "functions with more than 9 parameters (bundle them in a config):\n" + "\n".join(long)
