"""The entry point of a detection worker process: decode one exo view and detect its keypoints.

:func:`h2h.recovery.pipeline.detect_views` submits :func:`detect_worker` to a
:class:`DetectionPool` of spawned processes. A spawned process imports the module of the function
it runs, so this one imports only what decoding and detection need (capture, perception), not the
recovery stack; the second hand pass's search (:func:`h2h.recovery.redetect.find_hands`, run with
:meth:`DetectionPool.run`) imports that module, and with it part of the recovery stack, into the
process when it first runs there.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, NoReturn, TypeVar

from h2h import errors
from h2h.capture.video import VideoReader
from h2h.errors import H2HError, RecoveryError
from h2h.perception.detect import detect_view
from h2h.perception.hand_landmarks import HandCrops

_FRAME_QUEUE = None  # in a detection worker process: where each decoded frame is counted
#: Decoder threads of a detection worker: one. The views already run in parallel processes,
#: and FFmpeg's frame / swscale threads cost CPU (pose2sim-single, 1080x1920 H.264 to RGB:
#: ~16 against ~19 ms CPU per frame with FFmpeg's choice, measured under load).
DECODE_THREADS = 1


def init_detect_worker(queue) -> None:
    """Pool initializer: each decoded frame is counted on ``queue`` (the parent shows progress)."""
    global _FRAME_QUEUE
    _FRAME_QUEUE = queue


def detect_worker(
    args: tuple, on_frame: Callable[[str], None] | None = None
) -> tuple[str, Any, dict[str, float], HandCrops | None]:
    """Decode + detect one exo view in a worker process; errors come back as (kind, message).

    Each frame is counted through ``on_frame(camera)`` (in this process) or the worker's queue.
    ``args[4]``: a budget [MiB] for the missed hands' crops (:class:`HandCrops`), or None (none kept).
    """
    camera, path, image_size, pconfig, crop_budget_mb = args
    if on_frame is None and _FRAME_QUEUE is not None:
        on_frame = _FRAME_QUEUE.put
    timings: dict[str, float] = {}
    crops = HandCrops(crop_budget_mb) if crop_budget_mb is not None else None
    try:
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        decode_s = [0.0]

        def frames():
            with VideoReader(path, threads=DECODE_THREADS) as reader:
                it = iter(reader)
                while True:
                    t = time.perf_counter()
                    try:
                        item = next(it)
                    except StopIteration:
                        return
                    finally:
                        decode_s[0] += time.perf_counter() - t
                    if on_frame is not None:
                        on_frame(camera)
                    yield item

        vk = detect_view(frames(), camera, image_size, pconfig, timings=timings, hand_crops=crops)
        timings["decode"] = decode_s[0]
        timings["view_total"] = time.perf_counter() - t0
        timings["cpu_s"] = time.process_time() - cpu0  # CPU seconds of this worker (all its threads)
        return camera, vk, timings, crops
    except H2HError as err:
        return camera, (type(err).__name__, str(err)), timings, None


def raise_from_worker(kind: str, message: str) -> NoReturn:
    """Raise a worker's error (:func:`detect_worker`'s ``(kind, message)``) in the caller: the same
    :class:`H2HError` subclass where ``kind`` names one, else a :class:`RecoveryError`."""
    cls = getattr(errors, kind, None)
    if isinstance(cls, type) and issubclass(cls, H2HError):
        try:
            raise cls(message)
        except TypeError:
            pass
    raise RecoveryError(message)


def worker_died(exc: BaseException) -> RecoveryError:
    """The user-facing error for a detection process that died or could not start (exit 1, with
    the fix): a script without the ``__main__`` guard (spawned processes re-run it), or memory."""
    return RecoveryError(
        f"a detection worker process died or could not start ({exc}); if you call recover_session from "
        "a script, guard it with `if __name__ == '__main__':`, or use workers=1 (also when memory is short)"
    )


_R = TypeVar("_R")


def _reporting_errors(fn: Callable[..., Any], *args: Any) -> tuple[bool, Any]:
    """In a pool process (:meth:`DetectionPool.run`): ``(True, fn(*args))``, or ``(False, (kind,
    message))`` for an :class:`H2HError` it raised."""
    try:
        return True, fn(*args)
    except H2HError as err:
        return False, (type(err).__name__, str(err))


def pool_size(workers: int, jobs: int) -> int:
    """Detection processes for ``jobs`` views and at most ``workers`` processes; 0: detect in this
    process (one process asked for, or a single view: spawning one costs its start-up for nothing)."""
    return 0 if workers <= 1 or jobs <= 1 else min(workers, jobs)


class DetectionPool:
    """``workers`` spawned detection processes, started now: each one's start-up (the interpreter,
    its imports) runs while the caller goes on (``h2h recover`` reads the calibration and probes the
    videos meanwhile), not after it. A context manager; :func:`h2h.recovery.pipeline.detect_views`
    submits :func:`detect_worker` jobs to :attr:`executor` and reads the frame counts on :attr:`frames`;
    :meth:`run` runs one function there (the second hand pass's search).
    Spawned, not forked: MediaPipe / OpenCV threads do not survive a fork.
    """

    def __init__(self, workers: int):
        ctx = mp.get_context("spawn")
        self.workers = int(workers)
        self.frames = ctx.Queue()  # one camera name per decoded frame (init_detect_worker)
        self.executor = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx,
                                            initializer=init_detect_worker, initargs=(self.frames,))
        # The executor spawns a process per submitted job while none is idle, so one no-op job per
        # worker starts them all now (not at the first detection jobs).
        try:
            for _ in range(self.workers):
                self.executor.submit(os.getpid)
        except BaseException as exc:  # a process could not be spawned (EAGAIN, ENOMEM) or Ctrl-C:
            self.executor.shutdown(wait=False, cancel_futures=True)  # no __exit__ will run: stop
            self.frames.close()  # the ones already started, here
            if isinstance(exc, (OSError, BrokenProcessPool)):
                raise worker_died(exc) from exc
            raise

    def run(self, fn: Callable[..., _R], *args: Any) -> _R:
        """``fn(*args)`` in one of the processes (``fn`` and ``args`` pickled), its result; an
        :class:`H2HError` it raises comes back as ``(kind, message)``, as :func:`detect_worker`'s
        do, and is raised here by :func:`raise_from_worker` (an error whose ``__init__`` takes more
        than the message would not unpickle); a process that died is a :class:`RecoveryError`
        with the fix (:func:`worker_died`)."""
        try:
            ok, out = self.executor.submit(_reporting_errors, fn, *args).result()
        except BrokenProcessPool as exc:
            raise worker_died(exc) from None
        if not ok:
            raise_from_worker(*out)
        return out

    def close(self) -> None:
        """Shut the processes down (jobs not started are cancelled) and close the frame queue."""
        self.executor.shutdown(wait=True, cancel_futures=True)
        self.frames.close()

    def __enter__(self) -> DetectionPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
