"""``ambigrasp demo``: one scene per object — what the estimator concluded, and the grasp.

For each object: reset a ``Grasp-v0`` scene, perceive it, print the estimator's conclusion
(ambiguous or not, axis, modes, confidence, chosen pose and its error against the truth),
execute the scripted grasp on that perception and print the outcome. Writes, per object, the
camera image with every hypothesis drawn, the four-panel Bingham plot of the hypotheses and a
GIF of the grasp rollout, plus ``summary.json``.

A whole-system command (envs, perception and a scripted policy together), so it lives in the
top-level package; the CLI's ``demo`` calls :func:`run_demo`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from ambigrasp.envs.grasp import GraspEnv
from ambigrasp.envs.overlay import draw_pose_set
from ambigrasp.envs.rendering import SceneRenderer
from ambigrasp.policies.scripted import ScriptedGraspPolicy


def _save_png(path: Path, image: np.ndarray) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    Image.fromarray(image).save(tmp, format="PNG")
    tmp.replace(path)


def _save_gif(path: Path, frames: list[np.ndarray], fps: int = 10) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    imgs = [Image.fromarray(f) for f in frames]
    imgs[0].save(
        tmp, format="GIF", save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0
    )
    tmp.replace(path)


def default_perception() -> str:
    """``multi`` when the shipped multi-hypothesis checkpoint is installed, else ``oracle``."""
    from ambigrasp.envs.estimator_perception import shipped_checkpoint

    return "multi" if shipped_checkpoint("multi") is not None else "oracle"


def run_demo(
    out_dir: Path,
    objects: list[str],
    perception: str = "auto",
    seed: int = 0,
    json_path: str | None = None,
    mode_check: str | None = None,
) -> int:
    from ambigrasp.fileio import write_json_atomic

    if perception == "auto":
        perception = default_perception()
    if mode_check is None and perception != "oracle":
        from ambigrasp.envs.estimator_eval import load_for_evaluation

        # The checkpoint's own calibrated mode check (and with it its ambiguity test).
        mode_check = load_for_evaluation(perception)[0].config.mode_check
    out_dir.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {
        "perception": perception,
        "mode_check": mode_check,
        "seed": seed,
        "objects": {},
    }
    check = f", {mode_check} mode check" if perception != "oracle" else ""
    print(f"ambigrasp demo — perception: {perception}{check}, seed {seed}, pictures in {out_dir}/")
    for i, name in enumerate(objects):
        env = GraspEnv(object=name, perception=perception, randomize=True, mode_check=mode_check)
        viewer = SceneRenderer(env.scene.model, "overview", 256, 256)
        try:
            obs, info = env.reset(seed=seed + i)
            image = env.last_image
            assert image is not None  # reset() rendered the perception camera
            ps = env.pose_set
            cam = env.renderer.camera_pose(env.scene.data)
            truth = env.scene.object_pose(name)
            overlay = draw_pose_set(image, ps, env.renderer.K, cam, scale=4, truth=truth)
            _save_png(out_dir / f"{name}_hypotheses.png", overlay)
            _save_png(out_dir / f"{name}_camera.png", image)
            record: dict[str, Any] = {
                "gt_ambiguous": bool(info.get("gt_ambiguous", False)),
                "detected": ps is not None,
            }
            if ps is not None:
                record.update(
                    ambiguous=bool(ps.ambiguous),
                    axis=np.round(np.asarray(ps.axis), 3).tolist(),
                    modes=int(len(ps.modes)),
                    hypotheses=int(len(ps.hypotheses)),
                    rotation_std_deg=float(np.degrees(ps.rotation_std_rad)),
                    pose_position_m=np.round(np.asarray(ps.translation_m), 4).tolist(),
                    pose_quat_wxyz=np.round(np.asarray(ps.rotation), 4).tolist(),
                    rot_err_deg=float(info["rot_err_deg"]),
                    trans_err_mm=1000.0 * float(info["trans_err_m"]),
                )
                _bingham_png(out_dir / f"{name}_bingham.png", env, name)
            frames: list[np.ndarray] = []
            policy = ScriptedGraspPolicy(env.class_names)
            action = policy.predict(obs)
            grasp = env.grasp_from_action(action)
            outcome = env.execute_grasp(grasp, frame_callback=_recorder(frames, viewer, env))
            record.update(
                success=bool(outcome.success), lift_height_m=round(float(outcome.lift_height_m), 4)
            )
            if frames:
                _save_gif(out_dir / f"{name}_grasp.gif", frames)
            summary["objects"][name] = record
            _print_record(name, record)
        finally:
            viewer.close()
            env.close()
    wins = sum(r["success"] for r in summary["objects"].values())
    print(f"grasped {wins}/{len(objects)} objects")
    write_json_atomic(out_dir / "summary.json", summary)
    if json_path:
        write_json_atomic(json_path, summary)
    return 0


def _recorder(frames: list[np.ndarray], viewer: SceneRenderer, env: GraspEnv):
    """A frame callback appending overview renders of ``env`` to ``frames``."""

    def record() -> None:
        frames.append(viewer.rgb(env.scene.data))

    return record


def _bingham_png(path: Path, env: GraspEnv, name: str) -> None:
    """The paper's four-panel Bingham figure of the (camera-frame) hypotheses."""
    from ambigrasp.perception.plotting import plot_bingham

    ps = env.pose_set
    assert ps is not None  # the demo draws it for a detection only
    truth = env.scene.object_pose(name)[1]
    plot_bingham(
        np.asarray(ps.hypotheses),
        ground_truth=truth,
        path=path,
        title=f"{name}: hypotheses (world frame)",
    )


def _print_record(name: str, r: dict[str, Any]) -> None:
    if not r["detected"]:
        print(f"- {name:<16} nothing detected; grasp {'lifted' if r['success'] else 'missed'}")
        return
    amb = "AMBIGUOUS" if r["ambiguous"] else "unambiguous"
    axis = ""
    if r["ambiguous"]:
        has_axis = any(abs(a) > 0 for a in r["axis"])
        axis = f" axis {r['axis']}" if has_axis else " (several symmetry axes)"
    print(
        f"- {name:<16} {amb:<11} (truth: {'ambiguous' if r['gt_ambiguous'] else 'unambiguous'}){axis}; "
        f"{r['hypotheses']} hypotheses, {r['modes']} mode(s), spread {r['rotation_std_deg']:.1f} deg; "
        f"error {r['rot_err_deg']:.1f} deg / {r['trans_err_mm']:.0f} mm; "
        f"grasp {'LIFTED' if r['success'] else 'missed'} ({100 * r['lift_height_m']:.1f} cm)"
    )
