"""Learning curves of train-policy (issue 17): success rate against env steps, mean and
min-max band over seeds, per (env, algo, perception, action frame).

Each arm ``ENV:ALGO:PERCEPTION:FRAME`` is one ``ambigrasp train-policy --seeds S1,S2,...
--eval-freq F --curve-episodes E`` (:func:`ambigrasp.policies.train.train_seeds`) into
``OUT/<arm>/seed_<S>/``: the zoo hyperparameters (``assets/zoo/<algo>.yml``) unless ``--set``
overrides one, and every ``F`` env steps (and at the start and the end) the deterministic
policy on ``E`` seeded episodes of a separate env (the same scenes at every point). Then every
``curve.json`` under ``OUT`` is gathered (:mod:`ambigrasp.policies.curves`) into ``--json``
(``{"runs": [{"env", "algo", "perception", "action_frame", "seed", "steps", "success_rate"}]}``),
``--csv`` (one row per point) and ``--png`` (by default ``OUT/curves.{json,csv,png}``, so a
trial run never overwrites the committed figures, which are written only where a command
names them). A seed whose run ended
(``OUT/<arm>/seed_<S>/final_model.zip`` and, with ``--eval-episodes``, ``eval.json`` written)
is done and skipped, so an interrupted sweep continues where it stopped and a later call adds
seeds to an arm (``--set resume=true`` also resumes a seed's run from its last checkpoint);
``--gather-only`` only gathers.

The committed figures (``benchmarks/results/rl_curves.{json,csv}``, ``docs/rl_curves.png``)
are to be produced by (one core per seed with ``--workers``)::

    MUJOCO_GL=egl python benchmarks/rl_curves.py --total-timesteps 50000 --seeds 0,1,2 \\
        --eval-freq 2500 --curve-episodes 50 --workers 2 --out runs/rl_curves \\
        --json benchmarks/results/rl_curves.json --csv benchmarks/results/rl_curves.csv \\
        --png docs/rl_curves.png
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy/torch load; the workers inherit it
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

DEFAULT_ARMS = tuple(
    f"Grasp-v0:ppo:{perception}:{frame}"
    for perception in ("oracle", "single", "multi")
    for frame in ("world", "object")
)
"""PPO on Grasp-v0 under each perception and action frame (the ablation's grid)."""


def parse_arm(text: str) -> dict[str, str]:
    """``"Grasp-v0:ppo:multi:object"`` -> the config fields (the ``ambigrasp/`` prefix of the
    env id is optional)."""
    parts = text.split(":")
    if len(parts) != 4 or not all(parts):
        raise ValueError(
            f"an arm is ENV:ALGO:PERCEPTION:FRAME (e.g. Grasp-v0:ppo:multi:object), got {text!r}"
        )
    env, algo, perception, frame = parts
    env = env if "/" in env else f"ambigrasp/{env}"
    return {"env": env, "algo": algo, "perception": perception, "action_frame": frame}


# PolicyTrainConfig fields this script sets itself (from --arms and its own flags).
_SET_BY_SCRIPT = (
    "env", "algo", "perception", "action_frame", "total_timesteps", "eval_freq",
    "curve_episodes", "eval_episodes", "progress", "out", "seed",
)  # fmt: skip


def parse_set(items: list[str]) -> dict[str, Any]:
    """``["n_steps=64", "object=box"]`` -> ``{"n_steps": 64, "object": "box"}`` (JSON values,
    else strings; a field that holds text keeps the text, so ``net_arch=256`` stays "256");
    the names must be PolicyTrainConfig fields that this script does not set itself."""
    from ambigrasp.policies.train import PolicyTrainConfig

    types = {f.name: str(f.type) for f in dataclasses.fields(PolicyTrainConfig)}
    fields = sorted(n for n in types if n not in _SET_BY_SCRIPT)
    out: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip().replace("-", "_")
        if sep and name in _SET_BY_SCRIPT:
            raise ValueError(
                f"--set {item!r}: {name} is set by --arms or this script's own flag; allowed "
                f"fields: {fields}"
            )
        if not sep or name not in types:
            raise ValueError(
                f"--set takes FIELD=VALUE with a PolicyTrainConfig field, got {item!r}; fields: {fields}"
            )
        try:
            decoded = json.loads(value)
        except json.JSONDecodeError:
            decoded = value
        text_only = "str" in types[name] and not any(
            t in types[name] for t in ("int", "float", "bool")
        )
        out[name] = value if text_only and not isinstance(decoded, str) else decoded
    return out


def arm_name(arm: dict[str, str]) -> str:
    return "__".join(
        (arm["env"].split("/")[-1], arm["perception"], arm["action_frame"], arm["algo"])
    )


def finished_seeds(folder: Path, eval_episodes: int) -> set[int]:
    """Seeds of the arm in ``folder`` whose run ended: ``seed_<S>/final_model.zip`` saved and,
    with ``eval_episodes > 0``, its final evaluation ``eval.json`` written."""
    done = set()
    for path in folder.glob("seed_*/final_model.zip"):
        suffix = path.parent.name.removeprefix("seed_")
        evaluated = eval_episodes == 0 or (path.parent / "eval.json").is_file()
        if suffix.lstrip("-").isdigit() and evaluated:
            done.add(int(suffix))
    return done


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--arms",
        default=",".join(DEFAULT_ARMS),
        help="comma list of ENV:ALGO:PERCEPTION:FRAME (default: %(default)s)",
    )
    p.add_argument("--seeds", default="0,1,2", help="comma list of seeds (default: %(default)s)")
    p.add_argument(
        "--total-timesteps",
        type=int,
        default=50_000,
        help="env steps per run (default: %(default)s)",
    )
    p.add_argument(
        "--eval-freq",
        type=int,
        default=2_500,
        help="env steps between curve points (default: %(default)s)",
    )
    p.add_argument(
        "--curve-episodes",
        type=int,
        default=50,
        help="episodes per curve point (default: %(default)s)",
    )
    p.add_argument(
        "--eval-episodes",
        type=int,
        default=0,
        help="final per-object evaluation episodes of each run (default: %(default)s: none)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="further PolicyTrainConfig fields of every run (repeatable)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="local processes training seeds in parallel (default: %(default)s)",
    )
    p.add_argument(
        "--out", default="runs/rl_curves", help="run folders, one per arm (default: %(default)s)"
    )
    for ext in ("json", "csv", "png"):
        p.add_argument(
            f"--{ext}",
            help=f"the gathered curves as {ext.upper()} (default: OUT/curves.{ext}; the "
            f"committed figures pass their paths, see above)",
        )
    p.add_argument(
        "--gather-only",
        action="store_true",
        help="train nothing: gather the curves already under --out",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    args = p.parse_args(argv)

    from ambigrasp.policies.curves import find_curves, gather_curves, write_curves
    from ambigrasp.policies.train import PolicyTrainConfig, train_seeds

    try:
        arms = [parse_arm(a) for a in args.arms.split(",") if a.strip()]
        try:
            seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
        except ValueError:
            raise ValueError(
                f"--seeds {args.seeds!r}; allowed: a comma list of integer seeds (e.g. 0,1,2)"
            ) from None
        extra = parse_set(args.set)
        out = Path(args.out)
        if not args.gather_only:
            for arm in arms:
                folder = out / arm_name(arm)
                done = finished_seeds(folder, args.eval_episodes)
                todo = [s for s in seeds if s not in done]
                if not todo:
                    print(f"{folder}: seeds {seeds} done, skipped")
                    continue
                cfg = PolicyTrainConfig(
                    **arm,
                    **{
                        "total_timesteps": args.total_timesteps,
                        "eval_freq": args.eval_freq,
                        "curve_episodes": args.curve_episodes,
                        "eval_episodes": args.eval_episodes,
                        "progress": not args.quiet,
                        "out": str(folder),
                        **extra,
                    },
                )
                print(f"{arm_name(arm)}: seeds {todo}, {cfg.total_timesteps} steps", flush=True)
                train_seeds(cfg, todo, workers=args.workers)
        if not out.is_dir():
            raise ValueError(f"--out {out} does not exist; allowed: a folder of earlier runs")
        paths = find_curves(out)
        payload = gather_curves(paths)
        episodes = sorted({json.loads(p.read_text())["eval_episodes"] for p in paths})
        title = (
            f"deterministic policy, {'/'.join(map(str, episodes))} episodes per point; "
            "mean and min-max over seeds"
        )
        json_path, csv_path, png_path = (
            getattr(args, ext) or out / f"curves.{ext}" for ext in ("json", "csv", "png")
        )
        written = write_curves(payload, json_path, csv_path, png_path, title=title)
    except ValueError as exc:
        print(f"rl_curves: {exc}", file=sys.stderr)
        return 2
    print(f"{len(payload['runs'])} runs from {out}; wrote {', '.join(map(str, written))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
