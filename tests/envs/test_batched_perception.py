"""Batched detection for vectorised envs (``ambigrasp.envs.batched_perception``): a batch
gives every image what the env's own networks give it (to tolerance), and a service refuses
networks that are not the env's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ambigrasp.envs.batched_perception import (
    DetectionClient,
    DetectionFailed,
    DetectionRequest,
    DetectionService,
    attach_detection_client,
    detector_spec,
    env_perceiver,
    weights_digest,
)
from ambigrasp.envs.grasp import GraspEnv


class _Loopback:
    """A connection whose far end is a service answering each request at once."""

    def __init__(self, service: DetectionService):
        self.service = service
        self._answers: list[object] = []
        self.sent = 0

    def send(self, obj: object) -> None:
        assert isinstance(obj, DetectionRequest)
        self.sent += 1
        self._answers.append(self.service.serve([obj])[0])

    def recv(self) -> object:
        return self._answers.pop(0)


@pytest.fixture(scope="module")
def envs():
    out = [GraspEnv(object="random", perception="multi", ground_truth=False) for _ in range(3)]
    yield out
    for e in out:
        e.close()


def _assert_same_detections(a, b) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.class_id == y.class_id
        np.testing.assert_allclose(x.score, y.score, atol=1e-5)
        np.testing.assert_allclose(x.box_xyxy, y.box_xyxy, atol=1e-3)
        np.testing.assert_allclose(x.center_px, y.center_px, atol=1e-3)
        # q and -q are one rotation: compare |<q, q'>| per hypothesis.
        dots = np.abs(np.sum(x.quaternions * y.quaternions, axis=-1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-5)
        np.testing.assert_allclose(x.depths_m, y.depths_m, rtol=1e-5)


def test_one_batch_detects_what_each_env_detects_alone(envs) -> None:
    from ambigrasp.perception.inference import Candidates

    requests, local, perceivers = [], [], []
    for i, env in enumerate(envs):
        env.reset(seed=10 + i)
        p = env_perceiver(env)
        assert p is not None
        perceivers.append(p)
        requests.append(DetectionRequest(detector_spec(p), env.last_image, env.renderer.K))
        local.append(p.detect(env.last_image, env.renderer.K))
    service = DetectionService()
    answers = service.serve(requests)
    assert service.batches == 1 and service.images == len(envs)  # one forward pass for all
    for got, want, p, req in zip(answers, local, perceivers, requests, strict=True):
        assert not isinstance(got, DetectionFailed)
        assert len(want) == 1  # the env's one target
        if p.detector.roi_size:
            # A window pose stage (the shipped one): the service answers the detector's
            # candidates and the env draws their windows and runs the pose stage.
            assert isinstance(got, Candidates) and got.class_id.numel() == 1
            got = p.roi_hypotheses(got, req.K)
        _assert_same_detections(got, want)


def test_an_env_perceives_through_the_service_as_by_itself(envs) -> None:
    env = envs[0]
    env.reset(seed=4)
    p = env_perceiver(env)
    image, K = env.last_image, env.renderer.K
    cam = env.renderer.camera_pose(env.scene.data)
    alone = p.perceive(image, K, cam, env.object_name, env.scene.table_top_z)
    link = _Loopback(DetectionService())
    assert attach_detection_client(env, link)
    try:
        served = p.perceive(image, K, cam, env.object_name, env.scene.table_top_z)
    finally:
        p.attach_detection(None)
    assert link.sent == 1
    assert served.best_mode == alone.best_mode and served.ambiguous == alone.ambiguous
    np.testing.assert_allclose(served.translation_m, alone.translation_m, atol=1e-5)
    assert abs(float(np.dot(served.rotation, alone.rotation))) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(served.mode_scores, alone.mode_scores, atol=1e-4)


def test_the_service_refuses_other_networks_and_checkpoint_free_perceivers(envs) -> None:
    p = env_perceiver(envs[0])
    spec = detector_spec(p)
    assert spec.digest == weights_digest(p.detector) and len(spec.digest) == 64
    forged = dataclasses.replace(spec, digest="0" * 64)
    service = DetectionService()
    with pytest.raises(ValueError, match="differ from those of the env"):
        service.detector(forged)
    # A failed group is answered as such (the client raises it), the others are served.
    image, K = envs[0].last_image, envs[0].renderer.K
    answers = service.serve([DetectionRequest(forged, image, K), DetectionRequest(spec, image, K)])
    assert isinstance(answers[0], DetectionFailed) and not isinstance(answers[1], DetectionFailed)
    client = DetectionClient(_Loopback(service), forged)
    with pytest.raises(ValueError, match="differ from those of the env"):
        client(image, K)
    with pytest.raises(ValueError, match="callable"):
        p.attach_detection(42)  # type: ignore[arg-type]
    saved = p.checkpoint
    p.checkpoint = None
    try:
        with pytest.raises(ValueError, match="not loaded from a checkpoint"):
            detector_spec(p)
    finally:
        p.checkpoint = saved


def test_oracle_envs_have_nothing_to_attach() -> None:
    env = GraspEnv(object="box", perception="oracle", ground_truth=False)
    try:
        assert env_perceiver(env) is None
        assert attach_detection_client(env, _Loopback(DetectionService())) is False
    finally:
        env.close()
