"""Batched detection for vectorised envs: one forward pass of the estimator's networks serves
every env that perceives in the same step (issue 17).

The envs' perception (:class:`~ambigrasp.envs.estimator_perception.EstimatorPerceiver`) is a
detection -- the detector and the crop pose stage on the camera image -- followed by
Algorithm 1's analysis and the render-based mode check, which need the env's own scene. Only
the detection is batched: a perceiver with a detection client attached
(:meth:`~.EstimatorPerceiver.attach_detection`) sends its image to a
:class:`DetectionService` over a connection and waits; the service runs the networks once on
all the images that wait and answers each; the rest of perception goes on in the env.

A pose stage that crops region-of-interest renders (``roi_size`` > 0) needs each window drawn
from the env's scene, which the service does not have: for such an estimator the service
batches the detector only and answers each env with its image's
:class:`~ambigrasp.perception.inference.Candidates`; the client draws their windows and runs
the pose stage in the env (:meth:`~ambigrasp.perception.inference.Estimator.roi_hypotheses`).

This module knows connections (``send``/``recv`` of picklable objects) and nothing of vector
envs; ``ambigrasp.policies.vec_perception`` drives Stable-Baselines3 vector envs with it
(``BatchedDummyVecEnv``: one process; ``BatchedSubprocVecEnv``: the service in the main
process, the envs in workers).

A batch gives each image what the env's own networks give it up to floating-point rounding
(torch's kernels at batch size B vs 1; ~1e-7 on the hypotheses): the same detections, and the
same poses to tolerance.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np

from ambigrasp.envs.estimator_perception import EstimatorPerceiver

if TYPE_CHECKING:
    from ambigrasp.perception.config import EstimatorConfig
    from ambigrasp.perception.inference import Candidates, Estimator, RawDetection

__all__ = [
    "Connection",
    "DetectionClient",
    "DetectionFailed",
    "DetectionRequest",
    "DetectionService",
    "DetectorSpec",
    "attach_detection_client",
    "detector_spec",
    "env_perceiver",
    "weights_digest",
]


class Connection(Protocol):
    """What a detection client needs of its end of a pipe (``multiprocessing`` connections
    and the in-process ones of ``ambigrasp.policies.vec_perception`` both are)."""

    def send(self, obj: Any) -> None: ...

    def recv(self) -> Any: ...


@dataclasses.dataclass(frozen=True)
class DetectorSpec:
    """Which networks and decoding settings a perceiver detects with; enough for a service
    in another process to load the same estimator and check that it is the same."""

    checkpoint: str
    """The estimator checkpoint (stem) the perceiver's networks were loaded from."""
    device: str
    """Where the perceiver's networks run (the service runs its copy there)."""
    config: EstimatorConfig
    """The perceiver's detector :class:`~ambigrasp.perception.model.EstimatorConfig`."""
    digest: str
    """:func:`weights_digest` of the perceiver's networks."""

    @property
    def key(self) -> str:
        """Requests with the same key share a forward pass."""
        return f"{self.digest}:{self.config!r}"


class DetectionRequest(NamedTuple):
    """One image to detect in, sent by a :class:`DetectionClient` to its service."""

    spec: DetectorSpec
    image: np.ndarray
    """``(H, W, 3)`` uint8 RGB."""
    K: np.ndarray
    """``(3, 3)`` OpenCV intrinsics."""


class DetectionFailed(NamedTuple):
    """The service's answer when it could not detect (the client raises ``error``)."""

    error: BaseException


def weights_digest(estimator: Estimator) -> str:
    """SHA-256 over the parameters and buffers of ``estimator``'s networks (the detector and
    the crop pose stage), in state-dict order: equal digests, equal networks."""
    h = hashlib.sha256()
    nets = [("model", estimator.model), ("pose_stage", estimator.pose_stage)]
    for prefix, net in nets:
        if net is None:
            continue
        for name, t in net.state_dict().items():
            h.update(f"{prefix}.{name}:{tuple(t.shape)}:{t.dtype}".encode())
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def detector_spec(perceiver: EstimatorPerceiver) -> DetectorSpec:
    """The :class:`DetectorSpec` of ``perceiver``'s detection.

    Raises:
        ValueError: the perceiver was built from an estimator object, not from a checkpoint
            (:meth:`~.EstimatorPerceiver.from_mode` records the path), so a service cannot
            load its networks.
    """
    if perceiver.checkpoint is None:
        raise ValueError(
            "this perceiver's estimator was not loaded from a checkpoint (checkpoint=None), so "
            "a detection service cannot load the same networks; allowed: perceivers made by "
            "EstimatorPerceiver.from_mode/from_config (every env's), or pass checkpoint=PATH"
        )
    det = perceiver.detector
    return DetectorSpec(
        checkpoint=str(perceiver.checkpoint),
        device=str(det.device),
        config=det.config,
        digest=weights_digest(det),
    )


FinishFn = Callable[["Candidates", np.ndarray], "list[RawDetection]"]
"""Completes one image's candidates with their hypotheses in the env (a region-of-interest
pose stage: :meth:`~.EstimatorPerceiver.roi_hypotheses`)."""


class DetectionClient:
    """A perceiver's detection through a :class:`DetectionService` at the other end of
    ``conn``: :meth:`__call__` sends the image and waits for the service's answer.

    Args:
        conn: the env's end of the connection to the service.
        spec: the perceiver's :func:`detector_spec` (the service checks it).
        finish: for an estimator whose pose stage crops region-of-interest renders, what
            turns the service's candidates into detections in the env (required then).
    """

    def __init__(self, conn: Connection, spec: DetectorSpec, finish: FinishFn | None = None):
        self.conn = conn
        self.spec = spec
        self.finish = finish

    def __call__(self, image: np.ndarray, K: np.ndarray) -> list[RawDetection]:
        from ambigrasp.perception.inference import Candidates

        K = np.asarray(K, np.float64)
        self.conn.send(DetectionRequest(self.spec, np.asarray(image), K))
        reply = self.conn.recv()
        if isinstance(reply, DetectionFailed):
            raise reply.error
        if isinstance(reply, Candidates):
            if self.finish is None:
                raise ValueError(
                    "the service answered with candidates (a region-of-interest pose stage) "
                    "but this client has no finish; allowed: DetectionClient(conn, spec, "
                    "finish=perceiver.roi_hypotheses), as attach_detection_client makes it"
                )
            return self.finish(reply, K)
        return list(reply)


def env_perceiver(env: Any) -> EstimatorPerceiver | None:
    """The estimator perceiver of a perceiving env (through its wrappers), or None (oracle
    perception, or an env without one)."""
    p = getattr(getattr(env, "unwrapped", env), "_perceiver", None)
    return p if isinstance(p, EstimatorPerceiver) else None


def attach_detection_client(env: Any, conn: Connection) -> bool:
    """Make ``env``'s perceiver detect through the service at the other end of ``conn``;
    False (nothing attached) for an env that does not detect (oracle perception)."""
    perceiver = env_perceiver(env)
    if perceiver is None:
        return False
    finish = perceiver.roi_hypotheses if perceiver.detector.roi_size else None
    perceiver.attach_detection(DetectionClient(conn, detector_spec(perceiver), finish))
    return True


class DetectionService:
    """Runs the detection of many envs' requests in one forward pass per detector.

    The networks are loaded once per checkpoint and device from the requests'
    :class:`DetectorSpec` (:func:`~ambigrasp.perception.checkpoint.load_estimator`), wrapped
    with each spec's own decoding settings, and checked against the spec's digest.
    """

    def __init__(self) -> None:
        self._loaded: dict[tuple[str, str], Estimator] = {}
        self._detectors: dict[str, Estimator] = {}
        self.batches = 0
        """Forward passes run so far."""
        self.images = 0
        """Images detected in so far."""

    def detector(self, spec: DetectorSpec) -> Estimator:
        """The estimator that detects for ``spec`` (loaded on first use).

        Raises:
            ValueError: the checkpoint's networks are not the ones the spec's perceiver has
                (its file changed since the env loaded it, or another device gave other
                weights).
        """
        det = self._detectors.get(spec.key)
        if det is not None:
            return det
        from ambigrasp.perception.checkpoint import load_estimator
        from ambigrasp.perception.inference import Estimator

        where = (spec.checkpoint, spec.device)
        if where not in self._loaded:
            self._loaded[where] = load_estimator(spec.checkpoint, device=spec.device)
        base = self._loaded[where]
        if weights_digest(base) != spec.digest:
            raise ValueError(
                f"the networks in {spec.checkpoint} (on {spec.device}) differ from those of the "
                "env that asked (its weights digest); allowed: envs whose estimator is the "
                "checkpoint's as it is on disk now"
            )
        det = Estimator(base.model, spec.config, pose_stage=base.pose_stage)
        self._detectors[spec.key] = det
        return det

    def serve(
        self, requests: Sequence[DetectionRequest]
    ) -> list[list[RawDetection] | Candidates | DetectionFailed]:
        """The most confident detection of each request's image (a list, empty if nothing
        was detected; ``EstimatorPerceiver.detect``'s answer) -- for a region-of-interest
        pose stage its :class:`~ambigrasp.perception.inference.Candidates`, which the client
        completes in the env -- or :class:`DetectionFailed` for the requests whose detector
        could not be built; one forward pass per detector."""
        out: list[list[RawDetection] | Candidates | DetectionFailed] = [[] for _ in requests]
        groups: dict[str, list[int]] = {}
        for i, r in enumerate(requests):
            groups.setdefault(r.spec.key, []).append(i)
        for idx in groups.values():
            spec = requests[idx[0]].spec
            try:
                det = self.detector(spec)
                images = np.stack([requests[i].image for i in idx])
                Ks = np.stack([requests[i].K for i in idx])
                found: list[list[RawDetection] | Candidates] = []
                if det.roi_size:
                    found.extend(det.detect_candidates(images, per_image=1))
                else:
                    found.extend(det.detect(images, Ks, per_image=1))
            except Exception as exc:  # answered to every waiting env, which raises it
                for i in idx:
                    out[i] = DetectionFailed(exc)
                continue
            self.batches += 1
            self.images += len(idx)
            for i, dets in zip(idx, found, strict=True):
                out[i] = dets
        return out
