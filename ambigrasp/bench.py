"""``ambigrasp bench``: CPU throughput of rendering, perception, environments and training.

Every figure is a median over repeated runs after a warm-up, measured in this process; ratios
(``*_speedup*``, ``*_over_*``) come from the same run. ``perception_ms_per_frame`` and the
estimator latencies run on one core (``torch.set_num_threads(1)``), as the targets state.

Machines differ by up to 2x in absolute speed, so perception is also reported against its
floor measured in the same loop (:func:`perception_breakdown`): one 128 px render of the
perception camera, one estimator pass (detector + crop pose stage for the top detection) and
Algorithm 1's analysis without the mode check. ``perception_over_floor`` is the frame's
time over that floor; the ``perception_*_ms`` figures say where the rest goes.

A whole-system command (it measures rendering, perception, the envs and policy training
together), so it lives in the top-level package, not in one layer; the CLI's ``bench`` calls
:func:`run_bench`. Perception's own micro-bench is :mod:`ambigrasp.perception.benchmark`.
"""

from __future__ import annotations

import os
import platform
import resource
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from ambigrasp.perception.benchmark import median_ms

if TYPE_CHECKING:
    from ambigrasp.perception.inference import Estimator

TARGETS: dict[str, tuple[str, float]] = {
    "perception_ms_per_frame": ("<=", 15.0),
    "perception_over_floor": ("<=", 1.3),  # issue 17
    "meanshift_speedup_vs_sklearn": (">=", 50.0),
    "grasp_multi_over_oracle_throughput": (">=", 0.7),  # issue 17 (was 0.5)
    "lift_steps_per_s": (">=", 1000.0),
    "analysis_ms_m30": ("<=", 1.0),
    "estimator_algorithm1_ms_m30": ("<=", 10.0),  # issue 4's estimator target
}

UNITS: dict[str, str] = {
    "render_fps_64": "frames/s",
    "render_fps_128": "frames/s",
    "estimator_ms_m1": "ms/image",
    "estimator_ms_m30": "ms/image",
    "analysis_ms_m30": "ms/set",
    "perception_ms_per_frame": "ms/frame",
    "perception_floor_ms": "ms/frame",
    "perception_over_floor": "x",
    "perception_render_ms": "ms/frame",
    "perception_detect_ms": "ms/frame",
    "perception_pose_stage_ms": "ms/frame",
    "perception_analysis_ms": "ms/frame",
    "perception_mode_check_render_ms": "ms/frame",
    "perception_mode_check_score_ms": "ms/frame",
    "estimator_algorithm1_ms_m30": "ms/image",
    "estimator_algorithm1_photometric_ms_m30": "ms/image",
    "meanshift_speedup_vs_sklearn": "x",
    "grasp_steps_per_s_oracle": "env steps/s",
    "grasp_steps_per_s_multi": "env steps/s",
    "grasp_multi_over_oracle_throughput": "x",
    "lift_steps_per_s": "env steps/s",
    "subproc2_speedup": "x",
    "ppo_env_steps_per_s": "env steps/s",
    "estimator_train_images_per_s": "images/s",
    "peak_rss_mb": "MiB",
}


def machine_description() -> dict[str, Any]:
    """CPU, core count and library versions of this machine."""
    import gymnasium
    import mujoco
    import stable_baselines3
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "mujoco": mujoco.__version__,
        "gymnasium": gymnasium.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "mujoco_gl": os.environ.get("MUJOCO_GL", ""),
        # llvmpipe's rasteriser threads (ambigrasp's default 0: the calling thread).
        "lp_num_threads": os.environ.get("LP_NUM_THREADS", ""),
    }


def _median_rate(fn: Callable[[], int], repeats: int, warmup: int = 1) -> float:
    """Median of (work units / second) over ``repeats`` calls of ``fn`` (returns units done)."""
    for _ in range(warmup):
        fn()
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = fn()
        rates.append(n / (time.perf_counter() - t0))
    return float(np.median(rates))


def _estimator(kind: str) -> tuple[Estimator, bool]:
    """The shipped estimator of ``kind``, or an untrained one of the same shape."""
    from ambigrasp.envs.estimator_perception import shipped_checkpoint
    from ambigrasp.envs.objects import OBJECT_NAMES
    from ambigrasp.perception.checkpoint import load_estimator
    from ambigrasp.perception.inference import Estimator
    from ambigrasp.perception.model import (
        DEFAULT_POSE_HIDDEN,
        EstimatorConfig,
        MultiHypothesisSSD,
    )

    stem = shipped_checkpoint(kind)
    if stem is not None:
        return load_estimator(stem), True
    cfg = EstimatorConfig(
        num_classes=len(OBJECT_NAMES),
        class_names=OBJECT_NAMES,
        num_hypotheses=1 if kind == "single" else 30,
        pose_hidden=DEFAULT_POSE_HIDDEN,
    )
    return Estimator(MultiHypothesisSSD(cfg).eval(), cfg), False


BREAKDOWN = (
    "perception_render_ms",
    "perception_detect_ms",
    "perception_pose_stage_ms",
    "perception_analysis_ms",
    "perception_mode_check_render_ms",
    "perception_mode_check_score_ms",
)
"""The stages of :func:`perception_breakdown`; the pose stage is part of the detection."""


def perception_breakdown(
    perceiver: Any, env: Any, repeats: int, target: str = "box", warmup: int = 3
) -> dict[str, float]:
    """Per-stage medians (ms) of the envs' perception of ``env``'s current scene, every stage
    timed in the same loop iteration on a fresh render, so that a busy machine slows all of
    them alike.

    Returns ``perception_ms_per_frame`` (render + :meth:`EstimatorPerceiver.perceive`, as
    the env perceives), the :data:`BREAKDOWN` stages, ``perception_floor_ms`` (render +
    detect + analysis: what perception cannot do without) and ``perception_over_floor``
    (the frame's median over the floor's).

    Args:
        perceiver: an :class:`~ambigrasp.envs.estimator_perception.EstimatorPerceiver` of
            ``env`` (its mode check is timed as configured: contour renders and scoring).
        env: a reset perceiving env (its scene, renderer and perception camera).
        repeats: loop iterations (medians over them), after ``warmup`` untimed ones.
        target: the object perceived (the scene's object).
    """
    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be an int >= 1, got {repeats!r}")
    renderer, data = env.renderer, env.scene.data
    K = renderer.K
    cam = renderer.camera_pose(data)
    est = perceiver.estimator
    pc = time.perf_counter
    samples: dict[str, list[float]] = {k: [] for k in ("frame", *BREAKDOWN)}
    for i in range(warmup + repeats):
        t0 = pc()
        image = renderer.rgb(data)
        t1 = pc()
        dets = perceiver.detect(image, K)
        t2 = pc()
        if not dets:
            raise ValueError(f"nothing detected in env's scene of {target!r}: no frame to time")
        det = max(dets, key=lambda d: d.score)
        pose_stage_s = _pose_stage_seconds(perceiver.detector, image, det, perceiver.roi_renderer)
        t3 = pc()
        ps = est.analyze(det, K, None)
        t4 = pc()
        # The mode check, as Algorithm 1 runs it: on the modes of an ambiguous set only.
        checked = len(ps.modes) > 1 or bool(ps.ambiguous)
        sil = perceiver.mode_silhouettes(cam, target, ps.modes, ps.mode_translations_m)
        t5 = pc()
        perceiver.contour_scores(image, sil, len(ps.modes))
        t6 = pc()
        perceiver.perceive(renderer.rgb(data), K, cam, target)
        t7 = pc()
        if i < warmup:
            continue
        samples["frame"].append(t7 - t6)
        samples["perception_render_ms"].append(t1 - t0)
        samples["perception_detect_ms"].append(t2 - t1)
        samples["perception_pose_stage_ms"].append(pose_stage_s)
        samples["perception_analysis_ms"].append(t4 - t3)
        samples["perception_mode_check_render_ms"].append(t5 - t4 if checked else 0.0)
        samples["perception_mode_check_score_ms"].append(t6 - t5 if checked else 0.0)
    out = {k: 1e3 * float(np.median(v)) for k, v in samples.items() if k != "frame"}
    out["perception_ms_per_frame"] = 1e3 * float(np.median(samples["frame"]))
    out["perception_floor_ms"] = (
        out["perception_render_ms"] + out["perception_detect_ms"] + out["perception_analysis_ms"]
    )
    out["perception_over_floor"] = out["perception_ms_per_frame"] / out["perception_floor_ms"]
    return out


def _pose_stage_seconds(
    detector: Any, image: np.ndarray, det: Any, roi_renderer: Any = None
) -> float:
    """Seconds of the crop pose stage (crop + network; with ``roi_size`` the window's render
    by ``roi_renderer`` too) on ``det``'s box, as ``Estimator.detect`` runs it for the top
    detection; 0.0 for an estimator without one."""
    import torch

    from ambigrasp.perception.inference import fixed_threads, in_memory_format_of
    from ambigrasp.perception.model import preprocess
    from ambigrasp.perception.pose_stage import crop_boxes, roi_boxes, roi_windows

    stage = detector.pose_stage
    if stage is None:
        return 0.0
    pc = stage.config
    dev = detector.device
    t0 = time.perf_counter()
    with torch.inference_mode(), fixed_threads(detector.num_threads):
        box = torch.as_tensor(np.asarray(det.box_xyxy, np.float32)[None], device=dev)
        index = torch.zeros(1, dtype=torch.long, device=dev)
        if pc.roi_size:
            win = roi_windows(box.double().cpu(), pc.context, pc.roi_margin)
            renders = roi_renderer(np.zeros(1, np.int64), win.numpy(), pc.roi_size)
            x = preprocess(torch.from_numpy(renders).to(dev))
            box = roi_boxes(box.double().cpu(), win, pc.roi_size).float().to(dev)
        else:
            x = preprocess(torch.from_numpy(np.ascontiguousarray(image[None])).to(dev))
        crops, _ = crop_boxes(x, index, box, pc.crop_size, pc.context)
        stage(in_memory_format_of(stage, crops), torch.tensor([det.class_id], device=dev))
    return time.perf_counter() - t0


def bench_rendering(quick: bool) -> dict[str, float]:
    from ambigrasp.envs.grasp import GraspEnv
    from ambigrasp.envs.rendering import SceneRenderer

    env = GraspEnv(object="box", ground_truth=False)
    env.reset(seed=0)
    out = {}
    n = 100 if quick else 300
    for size in (64, 128):
        r = SceneRenderer(env.scene.model, "perception", size, size)

        def burst(r: SceneRenderer = r) -> int:
            for _ in range(n):
                r.rgb(env.scene.data)
            return n

        out[f"render_fps_{size}"] = _median_rate(burst, 5 if quick else 9)
        r.close()
    env.close()
    return out


def bench_perception(quick: bool) -> dict[str, float]:
    import torch

    from ambigrasp.envs.estimator_perception import EstimatorPerceiver
    from ambigrasp.envs.grasp import GraspEnv
    from ambigrasp.perception.benchmark import run_analysis_benchmark

    torch.set_num_threads(1)
    out: dict[str, float] = {}
    reps = 20 if quick else 100
    env = GraspEnv(object="box", ground_truth=False)
    env.reset(seed=0)
    image = env.last_image
    assert image is not None  # reset() rendered the perception camera
    trained = {}
    for kind, key in (("single", "estimator_ms_m1"), ("multi", "estimator_ms_m30")):
        est, trained[kind] = _estimator(kind)

        def detect(est: Estimator = est) -> object:
            roi = env.renderer.rgb_windows if est.roi_size else None
            return est.detect(
                image,
                env.renderer.K,
                roi_renderer=None if roi is None else (lambda i, w, s: roi(env.scene.data, w, s)),
            )

        out[key] = median_ms(detect, reps)
    analysis = run_analysis_benchmark(quick=quick)
    out["analysis_ms_m30"] = analysis["analysis_ms_m30"]
    out["meanshift_speedup_vs_sklearn"] = analysis["meanshift_speedup_vs_sklearn"]
    est, _ = _estimator("multi")
    # The envs' default mode check: the paper's contour check.
    perceiver = EstimatorPerceiver(est, env, mode_check="contour")
    cam = env.renderer.camera_pose(env.scene.data)
    K = env.renderer.K

    # The frame (render + perception) and, in the same loop, its floor and breakdown.
    out.update(perception_breakdown(perceiver, env, reps))
    # Issue 4's figure: CNN + Algorithm 1 on a given image (the camera render excluded, the
    # mode check's silhouette renders included).
    # 3x the repetitions: this figure has a target, and a 20-sample median on a shared
    # 2-core machine wanders by ~1 ms.
    out["estimator_algorithm1_ms_m30"] = median_ms(
        lambda: perceiver.perceive(image, K, cam, "box"), 3 * reps
    )
    # The same with the photometric check (an RGB render per verified mode) and, for a
    # checkpoint calibrated for it, the render-equivalence test: no target, the price of it.
    photometric = EstimatorPerceiver(est, env, mode_check="photometric")
    out["estimator_algorithm1_photometric_ms_m30"] = median_ms(
        lambda: photometric.perceive(image, K, cam, "box"), reps
    )
    out["estimators_trained"] = float(trained["single"] and trained["multi"])
    env.close()
    torch.set_num_threads(os.cpu_count() or 1)
    return out


def _episodes_rates(
    arms: dict[str, dict[str, Any]], episodes: int, repeats: int, warmup: int = 1
) -> dict[str, float]:
    """Median env steps per second (reset + steps) of random actions on Grasp-v0 for each
    arm (name -> env kwargs), the arms' runs interleaved (a, b, a, b, ...) so that a shared
    machine's load slows them alike and their ratio holds."""
    import gymnasium as gym

    envs = {name: gym.make("ambigrasp/Grasp-v0", **kw) for name, kw in arms.items()}
    rng = np.random.default_rng(0)
    seeds = dict.fromkeys(envs, 0)

    def run(name: str) -> int:
        env, steps = envs[name], 0
        for _ in range(episodes):
            env.reset(seed=seeds[name])
            seeds[name] += 1
            done = False
            while not done:
                _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
                steps += 1
                done = term or trunc
        return steps

    rates: dict[str, list[float]] = {name: [] for name in envs}
    try:
        for r in range(warmup + repeats):
            for name in envs:
                t0 = time.perf_counter()
                n = run(name)
                if r >= warmup:
                    rates[name].append(n / (time.perf_counter() - t0))
    finally:
        for env in envs.values():
            env.close()
    return {name: float(np.median(v)) for name, v in rates.items()}


def bench_envs(quick: bool) -> dict[str, float]:
    import torch

    import ambigrasp  # noqa: F401
    from ambigrasp.envs.estimator_perception import shipped_checkpoint

    torch.set_num_threads(1)
    eps, reps = (10, 3) if quick else (30, 5)
    arms = {"oracle": {"object": "box", "perception": "oracle"}}
    if shipped_checkpoint("multi") is not None:
        arms["multi"] = {"object": "box", "perception": "multi"}
    rates = _episodes_rates(arms, eps, reps)
    out = {"grasp_steps_per_s_oracle": rates["oracle"]}
    if "multi" in rates:
        out["grasp_steps_per_s_multi"] = rates["multi"]
        out["grasp_multi_over_oracle_throughput"] = rates["multi"] / rates["oracle"]
    out.update(_bench_lift(quick))
    out["subproc2_speedup"] = _bench_subproc(quick)
    out["ppo_env_steps_per_s"] = _bench_ppo(quick)
    torch.set_num_threads(os.cpu_count() or 1)
    return out


def _bench_lift(quick: bool) -> dict[str, float]:
    import gymnasium as gym

    if "ambigrasp/Lift-v0" not in gym.registry:
        return {}
    env = gym.make("ambigrasp/Lift-v0", object="box")
    rng = np.random.default_rng(0)
    n = 1000 if quick else 5000

    def run() -> int:
        env.reset(seed=0)
        for _ in range(n):
            _, _, term, trunc, _ = env.step(
                rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            )
            if term or trunc:
                env.reset()
        return n

    rate = _median_rate(run, 3)
    env.close()
    return {"lift_steps_per_s": rate}


def _bench_subproc(quick: bool) -> float:
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    def make() -> gym.Env:
        import ambigrasp  # noqa: F401

        return gym.make("ambigrasp/Grasp-v0", object="box", ground_truth=False)

    steps = 20 if quick else 60
    rates = {}
    for workers, cls in ((1, DummyVecEnv), (2, SubprocVecEnv)):
        venv = cls([make] * workers)
        venv.seed(0)
        venv.reset()
        rng = np.random.default_rng(0)

        def run(venv=venv, workers=workers, rng=rng) -> int:
            for _ in range(steps):
                venv.step(rng.uniform(-1, 1, (workers, 4)).astype(np.float32))
            return steps * workers

        rates[workers] = _median_rate(run, 3)
        venv.close()
    return rates[2] / rates[1]


def _bench_ppo(quick: bool) -> float:
    import gymnasium as gym
    from stable_baselines3 import PPO

    env = gym.make("ambigrasp/Grasp-v0", object="box", ground_truth=False)
    n = 256 if quick else 1024
    model = PPO(
        "MultiInputPolicy",
        env,
        n_steps=128,
        batch_size=64,
        n_epochs=2,
        verbose=0,
        seed=0,
        device="cpu",
    )
    model.learn(64)
    t0 = time.perf_counter()
    model.learn(n, reset_num_timesteps=False)
    rate = n / (time.perf_counter() - t0)
    env.close()
    return rate


def bench_training(quick: bool) -> dict[str, float]:
    from ambigrasp.envs.dataset import DatasetConfig, SceneSampler
    from ambigrasp.envs.objects import OBJECT_NAMES
    from ambigrasp.perception.model import EstimatorConfig
    from ambigrasp.perception.train import train_samples_per_second

    sampler = SceneSampler(DatasetConfig())
    samples = [sampler.sample(0, "train", i) for i in range(32)]
    sampler.close()
    cfg = EstimatorConfig(
        num_classes=len(OBJECT_NAMES), class_names=OBJECT_NAMES, num_hypotheses=30
    )
    return {
        "estimator_train_images_per_s": train_samples_per_second(
            cfg, samples, steps=3 if quick else 8
        )
    }


def run_bench(quick: bool = False) -> dict[str, Any]:
    """Measure every figure; returns ``{"figures", "units", "targets", "machine", "settings"}``."""
    figures: dict[str, float] = {}
    for part in (bench_rendering, bench_perception, bench_envs, bench_training):
        figures.update(part(quick))
    figures["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    targets = {
        k: {"op": op, "target": v, "met": (figures[k] <= v if op == "<=" else figures[k] >= v)}
        for k, (op, v) in TARGETS.items()
        if k in figures
    }
    return {
        "figures": figures,
        "units": {k: UNITS.get(k, "") for k in figures},
        "targets": targets,
        "machine": machine_description(),
        "settings": {
            "quick": quick,
            "image_size": 128,
            "object": "box",
            "one_core": "estimator, perception, envs",
        },
    }


def write_csv(path: str, result: dict[str, Any]) -> None:
    """ManiSkill-style CSV: figure, value, unit, settings, machine (atomically)."""
    import csv
    import io
    import json
    from pathlib import Path

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["figure", "value", "unit", "settings", "machine"])
    machine = f"{result['machine']['cpu']} ({result['machine']['cores']} cores)"
    settings = json.dumps(result["settings"], sort_keys=True)
    for k, v in result["figures"].items():
        w.writerow([k, f"{v:.6g}", result["units"].get(k, ""), settings, machine])
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(buf.getvalue())
    tmp.replace(p)


def format_table(result: dict[str, Any]) -> str:
    lines = ["| figure | value | unit | target |", "|---|---:|---|---|"]
    for k, v in result["figures"].items():
        t = result["targets"].get(k)
        target = f"{t['op']} {t['target']:g} ({'met' if t['met'] else 'MISSED'})" if t else ""
        lines.append(f"| `{k}` | {v:.4g} | {result['units'].get(k, '')} | {target} |")
    return "\n".join(lines)
