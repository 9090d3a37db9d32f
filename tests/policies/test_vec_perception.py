"""Vector envs with batched perception (``ambigrasp.policies.vec_perception``): the same
observations, rewards and episode ends as SB3's unbatched ones (to tolerance), one forward
pass per vector step, and errors that reach the caller."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from ambigrasp.policies.vec_perception import (
    BatchedDummyVecEnv,
    make_batched_vec_env,
)

KWARGS = {"object": "random", "perception": "multi", "ground_truth": False}


def _rollout(venv, steps: int, n: int):
    rng = np.random.default_rng(0)
    obs = [venv.reset()]
    rewards, dones = [], []
    for _ in range(steps):
        o, r, d, _ = venv.step(rng.uniform(-1, 1, (n, 4)).astype(np.float32))
        obs.append(o)
        rewards.append(r)
        dones.append(d)
    return obs, np.array(rewards), np.array(dones)


def _assert_same(a, b) -> None:
    obs_a, rew_a, done_a = a
    obs_b, rew_b, done_b = b
    np.testing.assert_array_equal(rew_a, rew_b)
    np.testing.assert_array_equal(done_a, done_b)
    for oa, ob in zip(obs_a, obs_b, strict=True):
        assert oa.keys() == ob.keys()
        for k in oa:
            # A batch of B images rounds differently from B batches of one (~1e-6 here).
            np.testing.assert_allclose(oa[k], ob[k], rtol=0, atol=1e-4, err_msg=k)


@pytest.mark.parametrize("vec", ["dummy", "subproc"])
def test_batched_vec_envs_observe_what_the_unbatched_ones_do(vec: str) -> None:
    n, steps = 2, 3
    ref_env = make_batched_vec_env("ambigrasp/Grasp-v0", n, "dummy", False, 0, KWARGS)
    try:
        ref = _rollout(ref_env, steps, n)
    finally:
        ref_env.close()
    venv = make_batched_vec_env("ambigrasp/Grasp-v0", n, vec, True, 0, KWARGS)
    try:
        got = _rollout(venv, steps, n)
        # Every env perceives at every reset (one grasp per episode): one pass per step.
        assert venv.service.batches == steps + 1
        assert venv.service.images == n * (steps + 1)
        assert venv.get_attr("perception") == ["multi"] * n
    finally:
        venv.close()
    _assert_same(got, ref)


def test_oracle_envs_pass_through_without_detections() -> None:
    kwargs = {**KWARGS, "perception": "oracle"}
    venv = make_batched_vec_env("ambigrasp/Grasp-v0", 2, "dummy", True, 0, kwargs)
    ref_env = make_batched_vec_env("ambigrasp/Grasp-v0", 2, "dummy", False, 0, kwargs)
    try:
        got, ref = _rollout(venv, 2, 2), _rollout(ref_env, 2, 2)
        assert venv.service.batches == 0
    finally:
        venv.close()
        ref_env.close()
    _assert_same(got, ref)


class _Boom(gym.Env):
    def __init__(self) -> None:
        raise OSError("no such asset")


def test_an_env_that_fails_in_its_thread_raises_in_the_caller() -> None:
    with pytest.raises(RuntimeError, match="env 0 failed") as info:
        BatchedDummyVecEnv([_Boom])
    assert isinstance(info.value.__cause__, OSError)


def test_make_batched_vec_env_validates_its_arguments() -> None:
    with pytest.raises(ValueError, match="vec_env_cls='threads'"):
        make_batched_vec_env("ambigrasp/Grasp-v0", 2, "threads")
    with pytest.raises(ValueError, match="n_envs must be an int >= 1"):
        make_batched_vec_env("ambigrasp/Grasp-v0", 0)


def test_the_throughput_script_writes_its_table_and_json(tmp_path) -> None:
    """benchmarks/vec_throughput.py end to end on its smallest setting (schema, not speed)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "benchmarks" / "vec_throughput.py"
    out = tmp_path / "vec.json"
    args = ["--vec", "dummy", "--n-envs", "1", "--steps", "1", "--repeats", "1", "--warmup", "0"]
    r = subprocess.run(
        [sys.executable, str(script), *args, "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "| dummy | 1 |" in r.stdout
    doc = json.loads(out.read_text())
    (row,) = doc["rows"]
    for key in (
        "oracle_steps_per_s",
        "multi_unbatched_steps_per_s",
        "multi_batched_steps_per_s",
        "multi_unbatched_over_oracle",
        "multi_batched_over_oracle",
        "batched_speedup",
    ):
        assert row[key] > 0, key
    assert row["multi_batched_over_oracle"] == pytest.approx(
        row["multi_batched_steps_per_s"] / row["oracle_steps_per_s"]
    )
    assert row["images_per_batch"] == 1.0  # one env: one image per forward pass
    assert doc["settings"]["threads_per_process"] == 1
