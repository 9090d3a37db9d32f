"""Vector envs whose perceiving envs share one batched detection per step (issue 17).

Both are Stable-Baselines3 ``SubprocVecEnv``s in protocol: every env lives in a worker that
runs SB3's own worker loop, and the main side talks to it through a connection. A worker's
perceiver detects through a :class:`~ambigrasp.envs.batched_perception.DetectionClient` on
that connection; the main side's :class:`_Hub` answers, with one forward pass of the networks
(:class:`~ambigrasp.envs.batched_perception.DetectionService`) for all the workers that wait
when no worker is still running.

* :class:`BatchedDummyVecEnv`: one process, like SB3's ``DummyVecEnv``. Each env lives in its
  own thread (its GL context stays on it), and the threads take turns: the hub runs one at a
  time until it finishes or waits for its detection, so the process computes on one core as
  ``DummyVecEnv`` does, and the envs that perceive in a step share a batch.
* :class:`BatchedSubprocVecEnv`: one process per env, running at once, like
  ``SubprocVecEnv``; the networks run once, in the main process, for the waiting workers
  (whose images cross the pipe), while each worker keeps its own analysis and mode check.

Observations are those of the unbatched vector envs up to the rounding of a batched forward
pass (see :mod:`ambigrasp.envs.batched_perception`). Oracle envs never ask for a detection, so
these classes then behave as the SB3 ones.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
from collections import deque
from collections.abc import Callable, Sequence
from multiprocessing.connection import wait
from typing import Any, NamedTuple

import gymnasium as gym
from stable_baselines3.common.vec_env import SubprocVecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper, VecEnv
from stable_baselines3.common.vec_env.subproc_vec_env import _worker as _sb3_worker

from ambigrasp.envs.batched_perception import (
    DetectionFailed,
    DetectionRequest,
    DetectionService,
    attach_detection_client,
)

__all__ = ["BatchedDummyVecEnv", "BatchedSubprocVecEnv", "make_batched_vec_env"]


class _WorkerFailed(NamedTuple):
    """Sent by a thread worker whose env raised: the hub raises ``error`` in the caller."""

    error: BaseException


class _ThreadConnection:
    """One end of an in-process pipe between two threads (objects pass by reference)."""

    def __init__(self, inbox: queue.SimpleQueue[Any], outbox: queue.SimpleQueue[Any]):
        self._inbox, self._outbox = inbox, outbox

    @classmethod
    def pair(cls) -> tuple[_ThreadConnection, _ThreadConnection]:
        a: queue.SimpleQueue[Any] = queue.SimpleQueue()
        b: queue.SimpleQueue[Any] = queue.SimpleQueue()
        return cls(a, b), cls(b, a)

    def send(self, obj: Any) -> None:
        self._outbox.put(obj)

    def recv(self) -> Any:
        return self._inbox.get()

    def close(self) -> None:
        """Nothing to release (SB3's worker closes its end on ``close``)."""


class _NoParent:
    """Stands in for the parent's end that SB3's worker closes first (a process's copy of it);
    in a thread it is the main side's own end, which must stay open."""

    def close(self) -> None:
        pass


def _worker(remote: Any, parent_remote: Any, env_fn_wrapper: CloudpickleWrapper) -> None:
    """SB3's worker loop on an env whose perceiver detects through ``remote``."""
    make = env_fn_wrapper.var

    def make_attached() -> gym.Env:
        env = make()
        attach_detection_client(env, remote)
        return env

    _sb3_worker(remote, parent_remote, CloudpickleWrapper(make_attached))


def _thread_worker(remote: _ThreadConnection, env_fn_wrapper: CloudpickleWrapper) -> None:
    try:
        _worker(remote, _NoParent(), env_fn_wrapper)
    except BaseException as exc:  # the main side is waiting for this thread's answer
        remote.send(_WorkerFailed(exc))


class _Hub:
    """The main side of the workers' connections: it forwards SB3's commands, keeps the
    replies until SB3 reads them, and answers the workers' detection requests in batches.

    ``sequential``: run one worker at a time (threads, so that the process computes on one
    core): a command is forwarded when no worker runs, and a worker runs until it replies
    or asks for a detection. Otherwise every command is forwarded at once (processes).
    A batch is served when no worker runs and some wait for their detection.
    """

    def __init__(self, conns: Sequence[Any], sequential: bool, service: DetectionService):
        self.conns = list(conns)
        self.sequential = sequential
        self.service = service
        n = len(self.conns)
        self._replies: list[deque[Any]] = [deque() for _ in range(n)]
        self._queued: list[deque[Any]] = [deque() for _ in range(n)]
        self._running: set[int] = set()
        self._waiting: dict[int, DetectionRequest] = {}
        self._answers: dict[int, Any] = {}  # sequential: batch answers not yet handed back

    def send(self, i: int, msg: Any) -> None:
        if self.sequential and not (isinstance(msg, tuple) and msg and msg[0] == "close"):
            self._queued[i].append(msg)
            return
        self.conns[i].send(msg)
        if not (isinstance(msg, tuple) and msg and msg[0] == "close"):
            self._running.add(i)

    def recv(self, i: int) -> Any:
        while not self._replies[i]:
            self._advance(i)
        reply = self._replies[i].popleft()
        if isinstance(reply, _WorkerFailed):
            raise RuntimeError(f"env {i} failed in its worker thread") from reply.error
        return reply

    def _advance(self, i: int) -> None:
        if self._running:
            if self.sequential:  # the one running worker
                ready = list(self._running)
            else:  # processes: whichever have something to say
                done = wait([self.conns[j] for j in self._running])
                ready = [j for j in sorted(self._running) if self.conns[j] in done]
            for j in ready:
                self._take(j, self.conns[j].recv())
            return
        if self.sequential and self._answers:
            j = min(self._answers)
            self.conns[j].send(self._answers.pop(j))
            self._running.add(j)
            return
        if self.sequential:
            ready = [
                j for j in range(len(self.conns)) if self._queued[j] and j not in self._waiting
            ]
            if ready:
                j = ready[0]
                self.conns[j].send(self._queued[j].popleft())
                self._running.add(j)
                return
        if self._waiting:
            self._serve()
            return
        raise RuntimeError(f"waiting for env {i}, which was given nothing to do")

    def _take(self, j: int, msg: Any) -> None:
        self._running.discard(j)
        if isinstance(msg, DetectionRequest):
            self._waiting[j] = msg
        else:
            self._replies[j].append(msg)

    def _serve(self) -> None:
        order = sorted(self._waiting)
        answers = self.service.serve([self._waiting[j] for j in order])
        self._waiting.clear()
        for j, a in zip(order, answers, strict=True):
            if self.sequential:
                self._answers[j] = a
            else:
                self.conns[j].send(a)
                self._running.add(j)
        failed = [a for a in answers if isinstance(a, DetectionFailed)]
        if failed:  # the envs raise it too; say it here, where the caller sees it
            raise RuntimeError("the batched detection failed") from failed[0].error


class _HubRemote:
    """What SB3's ``SubprocVecEnv`` holds as ``remotes[i]``: worker ``i``'s connection,
    through the hub."""

    def __init__(self, hub: _Hub, i: int):
        self._hub, self._i = hub, i

    def send(self, msg: Any) -> None:
        self._hub.send(self._i, msg)

    def recv(self) -> Any:
        return self._hub.recv(self._i)

    def close(self) -> None:
        conn = self._hub.conns[self._i]
        if hasattr(conn, "close"):
            conn.close()


class _BatchedVecEnv(SubprocVecEnv):
    """SB3's ``SubprocVecEnv`` on hub-routed connections (see the module docstring)."""

    service: DetectionService
    """The detection service; its ``batches`` and ``images`` count the forward passes."""

    def _start(
        self,
        conns: Sequence[Any],
        workers: Sequence[threading.Thread | mp.process.BaseProcess],
        sequential: bool,
    ) -> None:
        self.waiting = False
        self.closed = False
        self.service = DetectionService()
        hub = _Hub(conns, sequential, self.service)
        self.remotes = [_HubRemote(hub, i) for i in range(len(conns))]
        self.processes = list(workers)
        self.remotes[0].send(("get_spaces", None))
        observation_space, action_space = self.remotes[0].recv()
        VecEnv.__init__(self, len(conns), observation_space, action_space)


class BatchedDummyVecEnv(_BatchedVecEnv):
    """One process, one env at a time (as SB3's ``DummyVecEnv``), and one batched
    detection for the envs that perceive in the same step.

    Args:
        env_fns: functions that make the envs (each is called in its env's thread).
    """

    def __init__(self, env_fns: list[Callable[[], gym.Env]]):
        conns, threads = [], []
        for i, fn in enumerate(env_fns):
            main_end, worker_end = _ThreadConnection.pair()
            t = threading.Thread(
                target=_thread_worker,
                args=(worker_end, CloudpickleWrapper(fn)),
                name=f"BatchedDummyVecEnv-{i}",
                daemon=True,
            )
            t.start()
            conns.append(main_end)
            threads.append(t)
        self._start(conns, threads, sequential=True)


class BatchedSubprocVecEnv(_BatchedVecEnv):
    """One process per env, as SB3's ``SubprocVecEnv``, with the networks' forward pass
    batched in the main process for the workers that wait for it.

    Args:
        env_fns: functions that make the envs (each is called in its worker process).
        start_method: as ``SubprocVecEnv``'s (default ``forkserver`` where available: EGL
            cannot be initialised again in a child forked after the parent rendered).
    """

    def __init__(self, env_fns: list[Callable[[], gym.Env]], start_method: str | None = None):
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(start_method)
        conns, procs = [], []
        for fn in env_fns:
            main_end, worker_end = ctx.Pipe()
            args = (worker_end, main_end, CloudpickleWrapper(fn))
            p = ctx.Process(target=_worker, args=args, daemon=True)  # type: ignore[attr-defined]  # typeshed: get_context(str) is a BaseContext, which lacks Process; every real context has it
            p.start()
            worker_end.close()
            conns.append(main_end)
            procs.append(p)
        self._start(conns, procs, sequential=False)


def make_batched_vec_env(
    env_id: str,
    n_envs: int,
    vec_env_cls: str = "dummy",
    batched: bool = True,
    seed: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> VecEnv:
    """``n_envs`` envs ``gym.make(env_id, **env_kwargs)`` in a vector env: SB3's
    ``DummyVecEnv``/``SubprocVecEnv`` (``batched=False``) or :class:`BatchedDummyVecEnv`/
    :class:`BatchedSubprocVecEnv`, seeded ``seed + i`` when ``seed`` is given.

    Raises:
        ValueError: ``vec_env_cls`` is not ``"dummy"`` or ``"subproc"``, or ``n_envs < 1``.
    """
    from stable_baselines3.common.vec_env import DummyVecEnv

    classes: dict[tuple[str, bool], Callable[[list[Callable[[], gym.Env]]], VecEnv]] = {
        ("dummy", False): DummyVecEnv,
        ("subproc", False): SubprocVecEnv,
        ("dummy", True): BatchedDummyVecEnv,
        ("subproc", True): BatchedSubprocVecEnv,
    }
    if vec_env_cls not in ("dummy", "subproc"):
        raise ValueError(f"vec_env_cls={vec_env_cls!r}; allowed: 'dummy', 'subproc'")
    if not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be an int >= 1, got {n_envs!r}")
    kwargs = dict(env_kwargs or {})
    fns: list[Callable[[], gym.Env]] = [_EnvMaker(env_id, kwargs) for _ in range(n_envs)]
    venv = classes[(vec_env_cls, bool(batched))](fns)
    if seed is not None:
        venv.seed(seed)
    return venv


class _EnvMaker:
    """A picklable ``gym.make(env_id, **kwargs)`` (registers the ambigrasp envs first)."""

    def __init__(self, env_id: str, kwargs: dict[str, Any]):
        self.env_id, self.kwargs = env_id, kwargs

    def __call__(self) -> gym.Env:
        import ambigrasp  # noqa: F401  (registers the envs in a fresh worker process)

        return gym.make(self.env_id, **self.kwargs)
