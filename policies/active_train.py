"""A learned ``ActiveGrasp-v0`` policy: PPO with the DeepSets pose-set encoder decides whether
to look, where, and how to act.

Warm-started, not from scratch: the policy is first fitted by behaviour cloning to the
``nbv`` planner's steps (looks and acts; a look's grasp entries are the act the planner would
take from that belief) in the episodes it wins, then fine-tuned by PPO on
the task reward (success minus the look costs). One policy serves every (object, task) case of
a perception mode: the training ``DummyVecEnv`` holds one env per case, the observation's
``task`` and ``target_direction`` keys tell them apart
(:class:`~ambigrasp.policies.extractor.HypothesisSetExtractor` reads them beside the set).
It acts in the ``object`` action frame (the grasp relative to a perceived mode), where the
handle pinch and the face-to-face pick are nearly constant.

Demonstration episodes use seeds ``3_000_000 + 1000 s + i`` (no ablation evaluates them).
The model is an SB3 ``.zip`` (pickled parts: for your own runs only, see
:mod:`ambigrasp.policies.rl`), with ``train.json`` beside it.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ambigrasp.fileio import write_json_atomic

if TYPE_CHECKING:
    import gymnasium as gym

    from ambigrasp.envs.active import ActiveGraspEnv

_DEMO_SEED_BASE = 3_000_000
_DEMO_SEED_STRIDE = 1000
TRAINER_VERSION = 2
"""Bumped when training changes under an unchanged config (2: the clone fits the wrapping
yaw and turn entries around the circle); a saved run of another version is trained again."""


@dataclass(frozen=True)
class ActivePPOConfig:
    """One learned-policy run (JSON-serialisable)."""

    perception: str = "multi"
    cases: tuple[tuple[str, str], ...] = ()
    """(object, task) pairs trained together; empty: the ablation's CASES."""
    bc_episodes: int = 40
    """nbv demonstration episodes per case (only the won ones are cloned)."""
    bc_epochs: int = 300
    ppo_steps: int = 0
    """PPO fine-tuning env steps after the clone (0: the clone alone)."""
    n_steps: int = 32
    """PPO rollout length per env."""
    learning_rate: float = 1e-4
    seed: int = 0

    def __post_init__(self) -> None:
        from ambigrasp.policies.active_ablation import PERCEPTIONS

        if self.perception not in PERCEPTIONS:
            raise ValueError(
                f"perception must be one of {list(PERCEPTIONS)}, got {self.perception!r}"
            )
        for name in ("bc_episodes", "bc_epochs", "n_steps"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if not isinstance(self.ppo_steps, int) or self.ppo_steps < 0:
            raise ValueError(f"ppo_steps must be an int >= 0, got {self.ppo_steps!r}")

    @property
    def all_cases(self) -> tuple[tuple[str, str], ...]:
        from ambigrasp.policies.active_ablation import CASES

        return self.cases or CASES


def _make_env(obj: str, task: str, perception: str) -> ActiveGraspEnv:
    from ambigrasp.envs.active import ActiveGraspEnv

    return ActiveGraspEnv(task=task, object=obj, perception=perception, action_frame="object")


def collect_demonstrations(cfg: ActivePPOConfig) -> tuple[dict[str, np.ndarray], np.ndarray, dict]:
    """Every step of the ``nbv`` planner's won episodes, per case; (obs, actions, stats)."""
    from ambigrasp.policies.active import ActivePolicy

    keep_obs: list[dict[str, np.ndarray]] = []
    keep_act: list[np.ndarray] = []
    stats: dict[str, Any] = {}
    for obj, task in cfg.all_cases:
        env = _make_env(obj, task, cfg.perception)
        expert = ActivePolicy("nbv", seed=cfg.seed)
        won = 0
        try:
            for i in range(cfg.bc_episodes):
                seed = _DEMO_SEED_BASE + _DEMO_SEED_STRIDE * cfg.seed + i
                obs, _ = env.reset(seed=seed)
                expert.reset(seed)
                steps = []
                done = False
                while not done:
                    action = expert.predict(obs, env)
                    # A look's grasp entries are those of the act the expert would take now,
                    # so that they always mean "the grasp from this belief" and a[0] alone
                    # decides between looking and acting.
                    target = action.copy()
                    if action[0] > 0:
                        target[2:] = expert.act_action(obs, env)[2:]
                    steps.append((obs, target))
                    obs, _, term, trunc, info = env.step(action)
                    done = bool(term or trunc)
                if info["is_success"]:
                    won += 1
                    for o, a in steps:
                        keep_obs.append(o)
                        keep_act.append(np.asarray(a, dtype=np.float32))
        finally:
            env.close()
        stats[f"{obj}/{task}"] = {"episodes": cfg.bc_episodes, "won": won}
    if not keep_obs:
        raise ValueError("nbv won no demonstration episode: nothing to clone")
    stacked = {k: np.stack([o[k] for o in keep_obs]) for k in keep_obs[0]}
    return stacked, np.stack(keep_act), stats


def train_active_ppo(cfg: ActivePPOConfig, out: Path) -> Path:
    """Clone nbv, fine-tune with PPO, save ``out/model.zip`` and ``out/train.json``."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ambigrasp.policies.extractor import default_policy_kwargs
    from ambigrasp.policies.train import behaviour_clone, clone_periodic_dims

    torch.manual_seed(cfg.seed)
    out.mkdir(parents=True, exist_ok=True)
    cases = cfg.all_cases
    fns: list[Callable[[], gym.Env]] = [
        functools.partial(_make_env, o, t, cfg.perception) for o, t in cases
    ]
    venv = DummyVecEnv(fns)
    venv.seed(cfg.seed)
    try:
        model = PPO(
            "MultiInputPolicy",
            venv,
            n_steps=cfg.n_steps,
            batch_size=min(64, cfg.n_steps * len(cases)),
            n_epochs=5,
            learning_rate=cfg.learning_rate,
            gamma=0.95,
            ent_coef=0.0,
            policy_kwargs=default_policy_kwargs(venv.observation_space),
            seed=cfg.seed,
            device="cpu",
            verbose=0,
        )
        obs, actions, demo_stats = collect_demonstrations(cfg)
        bc = behaviour_clone(
            model,
            obs,
            actions,
            len(actions),
            epochs=cfg.bc_epochs,
            seed=cfg.seed,
            periodic_dims=clone_periodic_dims(venv, "object"),
        )
        if cfg.ppo_steps > 0:
            model.learn(total_timesteps=cfg.ppo_steps, progress_bar=False)
        path = out / "model.zip"
        tmp = out / "model.tmp.zip"
        model.save(tmp)
        tmp.replace(path)
    finally:
        venv.close()
    write_json_atomic(
        out / "train.json",
        {
            "config": dataclasses.asdict(cfg),
            "demonstrations": demo_stats,
            "behaviour_cloning": bc,
            "warm_start": "behaviour cloning of nbv, then PPO",
            "trainer_version": TRAINER_VERSION,
        },
    )
    return path


def load_active_model(out: Path, cfg: ActivePPOConfig):
    """The model of ``out`` if it was trained with ``cfg`` by this trainer version, else None."""
    meta = out / "train.json"
    if not (out / "model.zip").is_file() or not meta.is_file():
        return None
    info = json.loads(meta.read_text())
    want = json.loads(json.dumps(dataclasses.asdict(cfg)))
    if info.get("config", {}) != want or info.get("trainer_version") != TRAINER_VERSION:
        return None
    from stable_baselines3 import PPO

    from ambigrasp.policies.rl import custom_objects

    return PPO.load(out / "model.zip", device="cpu", custom_objects=custom_objects())


class LearnedActivePolicy:
    """An ``ActivePolicy``-like wrapper of a trained model (``predict(obs, env)``)."""

    def __init__(self, model: Any):
        self.model = model

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset: the policy is deterministic."""

    def predict(self, obs: dict[str, np.ndarray], env: Any) -> np.ndarray:
        action, _ = self.model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32)


def evaluate_cases(
    model: Any, perception: str, cases: Sequence[tuple[str, str]], seeds: Sequence[int]
) -> list[list[dict[str, object]]]:
    """Per case, the episode records of the learned policy (``run_episode``'s)."""
    from ambigrasp.policies.active import run_episode

    policy = LearnedActivePolicy(model)
    out = []
    for obj, task in cases:
        env = _make_env(obj, task, perception)
        try:
            out.append([run_episode(env, policy, s) for s in seeds])
        finally:
            env.close()
    return out
