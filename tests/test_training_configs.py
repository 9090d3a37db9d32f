"""Both training entry points take their flags from one frozen config dataclass
(perception.config_flags): help from the field docs, choices from the Literal closed sets;
the renamed TrainConfig classes keep deprecated aliases; no library function takes an
argparse.Namespace."""

from __future__ import annotations

import argparse
import ast
import dataclasses
from pathlib import Path
from typing import Literal, get_args

import pytest

from ambigrasp.cli import _train_estimator_configs, build_parser
from ambigrasp.envs.estimator_training import EstimatorRun
from ambigrasp.envs.grasp import ActionFrame, RewardType
from ambigrasp.envs.perception_modes import PERCEPTION_MODES
from ambigrasp.perception.config import DEFAULT_POSE_HIDDEN
from ambigrasp.perception.config_flags import (
    add_config_arguments,
    check_choices,
    config_from_args,
    field_choices,
    field_docs,
)
from ambigrasp.perception.device import AMP_MODES
from ambigrasp.perception.loss import WTASchedule
from ambigrasp.perception.train import PRESETS, EstimatorTrainConfig, preset
from ambigrasp.perception.train_pose_stage import PoseStageTrainConfig
from ambigrasp.policies.rl import ALGORITHMS, AlgoName
from ambigrasp.policies.train import PolicyTrainConfig, hyperparameter_default_help

ROOT = Path(__file__).resolve().parents[1]


def _subparser(name: str) -> argparse.ArgumentParser:
    parser = build_parser()
    return parser._subparsers._group_actions[0].choices[name]  # type: ignore[union-attr]


def _actions(p: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {a.dest: a for a in p._actions}


def test_train_estimator_flags_are_the_config_fields() -> None:
    p = _subparser("train-estimator")
    actions = _actions(p)
    fields = {f.name for f in dataclasses.fields(EstimatorTrainConfig)} - {"preset"}
    assert fields <= set(actions)
    assert {f.name for f in dataclasses.fields(EstimatorRun)} <= set(actions)
    assert actions["wta"].choices == list(get_args(WTASchedule))
    assert actions["amp"].choices == list(AMP_MODES)
    assert actions["lr_schedule"].choices == ["constant", "cosine"]
    assert "--hypotheses" in actions["num_hypotheses"].option_strings  # the shipped commands'
    help_text = p.format_help()
    assert "Box-fit weight (Eq. 8, paper: 1)" in help_text  # a field docstring
    assert "(--preset default: 10000)" in help_text  # the preset's steps


def test_train_estimator_flags_replace_the_presets_values_only() -> None:
    args = build_parser().parse_args(
        [
            "train-estimator", "--preset", "smoke", "--hypotheses", "4", "--no-augment",
            "--lr", "0.002", "--wta", "annealed", "--data", "shards", "--resume",
            "--pose-hidden", "8",
        ]
    )  # fmt: skip
    train_cfg, est_cfg, run = _train_estimator_configs(args)
    assert train_cfg == preset("smoke", num_hypotheses=4, augment=False, lr=0.002, wta="annealed")
    assert train_cfg.steps == PRESETS["smoke"].steps  # not given: the preset's
    assert run == EstimatorRun(data="shards", resume=True)
    assert est_cfg.pose_hidden == (8,) and est_cfg.num_classes == len(est_cfg.class_names)
    args = build_parser().parse_args(["train-estimator"])
    train_cfg, est_cfg, run = _train_estimator_configs(args)
    assert train_cfg == PRESETS["default"] and run == EstimatorRun()
    assert est_cfg.pose_hidden == DEFAULT_POSE_HIDDEN
    with pytest.raises(SystemExit):  # a value outside the Literal set is argparse's error
        build_parser().parse_args(["train-estimator", "--wta", "hard"])


def test_train_estimator_refuses_bad_values_before_any_work(capsys, tmp_path) -> None:
    from ambigrasp.cli import main

    assert main(["train-estimator", "--steps", "0", "--out", str(tmp_path / "e")]) == 2
    assert "train-estimator: steps=0; allowed: >= 1" in capsys.readouterr().err
    assert main(["train-estimator", "--on-the-fly-images", "0", "--out", str(tmp_path)]) == 2
    assert "on_the_fly_images=0; allowed: an integer >= 1" in capsys.readouterr().err
    assert not (tmp_path / "e").exists()


def test_train_policy_choices_come_from_the_literals() -> None:
    actions = _actions(_subparser("train-policy"))
    assert actions["perception"].choices == list(PERCEPTION_MODES)
    assert actions["action_frame"].choices == list(get_args(ActionFrame))
    assert actions["reward_type"].choices == list(get_args(RewardType))
    assert actions["algo"].choices == ["ppo", "sac"] == list(get_args(AlgoName))
    assert sorted(ALGORITHMS) == list(get_args(AlgoName))  # the Literal names the SB3 classes
    with pytest.raises(ValueError, match=r"algo must be one of \['ppo', 'sac'\], got 'td3'"):
        PolicyTrainConfig(algo="td3")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"vec_env must be one of \['dummy', 'subproc'\]"):
        PolicyTrainConfig(vec_env="forkserver")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"action_frame must be one of \['world', 'object'\]"):
        PolicyTrainConfig(action_frame="camera")  # type: ignore[arg-type]


def test_policy_train_config_rename_keeps_a_deprecated_alias() -> None:
    import ambigrasp.policies.train as train

    with pytest.warns(DeprecationWarning, match="it is PolicyTrainConfig now"):
        old = train.TrainConfig
    assert old is train.PolicyTrainConfig
    assert train.PolicyTrainConfig is not EstimatorTrainConfig
    with pytest.raises(AttributeError, match="has no attribute 'nope'"):
        _ = train.nope


@dataclasses.dataclass(frozen=True)
class _Demo:
    """A config with every kind of field the flags support."""

    mode: Literal["a", "b"] = "a"
    """Which mode, percent sign 5% included."""
    count: int = 3
    """How many."""
    name: str | None = None
    """An optional name."""
    flag: bool = True
    """On or off."""
    ratio: float = 0.5
    """A ratio."""
    pick: str = dataclasses.field(default="x", metadata={"help": "chosen", "choices": ["x", "y"]})

    def __post_init__(self) -> None:
        check_choices(self)


def test_config_flags_cover_literals_optionals_bools_and_metadata() -> None:
    assert field_docs(_Demo)["mode"] == "Which mode, percent sign 5% included."
    assert field_choices(_Demo) == {"mode": ("a", "b"), "pick": ("x", "y")}
    p = argparse.ArgumentParser()
    add_config_arguments(p, _Demo)
    assert config_from_args(p.parse_args([]), _Demo) == _Demo()
    args = p.parse_args(["--mode", "b", "--count", "4", "--name", "n", "--no-flag", "--pick", "y"])
    assert config_from_args(args, _Demo) == _Demo("b", 4, "n", False, 0.5, "y")
    assert "Which mode, percent sign 5% included. (default: a)" in p.format_help()
    base = _Demo(count=9)
    q = argparse.ArgumentParser()
    add_config_arguments(q, _Demo, exclude=("pick",), base=base, base_label="base")
    assert vars(q.parse_args([])) == {}  # nothing given: nothing overrides the base
    assert config_from_args(q.parse_args(["--ratio", "0.25"]), _Demo, base) == _Demo(
        count=9, ratio=0.25
    )
    assert "How many. (base: 9)" in q.format_help() and "--pick" not in q.format_help()
    with pytest.raises(ValueError, match=r"mode='c'; allowed: \['a', 'b'\]"):
        _Demo(mode="c")  # type: ignore[arg-type]
    with pytest.raises(SystemExit):
        p.parse_args(["--mode", "c"])


def test_pose_stage_config_follows_the_same_convention() -> None:
    docs = PoseStageTrainConfig.field_help()
    assert docs["lam"] == "Depth weight of Eq. 10 (paper: 3)."
    assert field_choices(PoseStageTrainConfig)["wta"] == get_args(WTASchedule)
    with pytest.raises(ValueError, match=r"wta='hard'; allowed: \['relaxed', 'annealed'\]"):
        PoseStageTrainConfig(wta="hard")  # type: ignore[arg-type]


def _undocumented(cls: type) -> list[str]:
    """The flag fields of the config dataclass ``cls`` whose ``--help`` is not an attribute
    docstring: none, an empty one, or help kept in ``metadata["help"]`` instead."""
    docs = field_docs(cls)
    return [
        f.name
        for f in dataclasses.fields(cls)
        if f.init and (not docs.get(f.name) or "help" in f.metadata)
    ]


_TRAINING_CONFIGS = [
    # --preset is the CLI's own flag (it picks the base the other flags replace)
    ("train-estimator", EstimatorTrainConfig, {"preset"}),
    ("train-estimator", EstimatorRun, set()),
    ("train-pose-stage", PoseStageTrainConfig, set()),
    ("train-policy", PolicyTrainConfig, set()),
]


@pytest.mark.parametrize(
    ("command", "cls", "own_flag"),
    _TRAINING_CONFIGS,
    ids=[c.__name__ for _, c, _ in _TRAINING_CONFIGS],
)
def test_training_configs_get_their_help_from_field_docstrings(
    command: str, cls: type, own_flag: set[str]
) -> None:
    assert _undocumented(cls) == []
    docs = field_docs(cls)
    actions = _actions(_subparser(command))
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    assert names <= set(actions)
    for name in sorted(names - own_flag):
        text = actions[name].help
        assert text is not None and text.startswith(docs[name].replace("%", "%%")), name
    if cls is PolicyTrainConfig:  # the hyperparameters' help adds the zoo-default provenance
        provenance = hyperparameter_default_help("gamma")
        assert provenance.startswith("(default: assets/zoo/<algo>.yml's entry for --env: ")
        assert actions["gamma"].help == f"discount factor {provenance}"


@dataclasses.dataclass(frozen=True)
class _HalfDocumented:
    documented: int = 1
    """Has a docstring."""
    bare: int = 2
    in_metadata: int = dataclasses.field(default=3, metadata={"help": "the old convention"})
    empty: int = 4
    """ """


def test_undocumented_finds_fields_without_a_docstring() -> None:
    assert _undocumented(_HalfDocumented) == ["bare", "in_metadata", "empty"]
    assert _undocumented(_Demo) == ["pick"]


def _namespace_params(path: Path, root: Path = ROOT) -> list[str]:
    """``file:line function`` for every parameter annotated with argparse.Namespace."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            for arg in [*node.args.args, *node.args.kwonlyargs, *node.args.posonlyargs]:
                if arg.annotation is not None and "Namespace" in ast.unparse(arg.annotation):
                    out.append(f"{path.relative_to(root)}:{node.lineno} {node.name}")
    return out


def test_no_library_function_takes_an_argparse_namespace() -> None:
    found: list[str] = []
    for folder in ("envs", "perception", "policies", "ambigrasp"):
        for path in sorted((ROOT / folder).glob("*.py")):
            if folder == "ambigrasp" and path.name.startswith("cli"):
                continue  # the command line itself
            found += _namespace_params(path)
    # The argparse adapters (parsed flags -> the typed config) are the one exception.
    adapters = [f for f in found if f.endswith(" config_from_args")]
    assert found == adapters and len(adapters) == 2, found


def test_checker_sees_a_namespace_parameter(tmp_path: Path) -> None:
    f = tmp_path / "probe.py"
    f.write_text("import argparse\ndef run(n: int, *, args: argparse.Namespace) -> None: ...\n")
    assert _namespace_params(f, tmp_path) == ["probe.py:2 run"]
