"""Several pipelines side by side: frame-level parallelism for throughput on a small CPU.

One GraspPipeline with 2 onnxruntime threads leaves cores idle: the convolutions
of a 0.6 M model at 416x416 do not split well over threads, and letterbox, NMS
and grasp extraction run on one core while the other waits. N pipelines with
their own single-thread sessions, each taking the next frame, keep every core
busy: throughput rises, and each frame's latency is that of a one-thread
pipeline. onnxruntime and most of OpenCV release the GIL, so worker threads
are enough; the Python parts of grasp extraction still take turns.

Results come back in the order the frames went in. At most `max_pending`
frames are in flight, so a long video or a camera does not pile up in memory.
Use it where frames queue up (a video, a batch of images, a camera faster than
the pipeline); for the lowest latency on one frame at a time use GraspPipeline
with all threads.
"""

from __future__ import annotations

import os
import queue
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from edgegrasp.runtime.detector import Detector
from edgegrasp.runtime.pipeline import FrameResult, GraspPipeline
from edgegrasp.runtime.sources import Frame

FrameLike = Any  # a source Frame (open_source), a colour image, or a (colour, depth[, name]) tuple


class FrameError(RuntimeError):
    """A frame failed in a worker; `index` is its position in the input."""

    def __init__(self, index: int, name: str | None, error: BaseException):
        where = f"frame {index}" + (f" ({name})" if name else "")
        super().__init__(f"{where}: {type(error).__name__}: {error}")
        self.index, self.name, self.error = index, name, error


class StreamPipeline:
    """`streams` GraspPipelines, `threads_per_stream` onnxruntime threads each (default: cores // streams).

    model: an exported .onnx path, or a callable threads -> Detector (a peer adapter, say) called once per stream.

    pipeline_options go to every GraspPipeline (camera, cam_to_robot, grasp_params, gripper, grasps,
    plan_options); detector_options to every Detector (providers, conf, iou, max_det, multi_label).
    """

    def __init__(
        self,
        model: str | os.PathLike | Callable[[int], Detector],
        streams: int = 2,
        threads_per_stream: int | None = None,
        max_pending: int | None = None,
        detector_options: dict[str, Any] | None = None,
        **pipeline_options: Any,
    ) -> None:
        if not isinstance(streams, int) or streams < 1:
            raise ValueError(f"streams must be an integer >= 1, got {streams!r}")
        if threads_per_stream is None:
            threads_per_stream = max(1, (os.cpu_count() or 1) // streams)
        if threads_per_stream < 1:
            raise ValueError(f"threads_per_stream must be >= 1, got {threads_per_stream!r}")
        self.streams, self.threads_per_stream = streams, threads_per_stream
        self.max_pending = max_pending or 2 * streams
        if self.max_pending < streams:
            raise ValueError(f"max_pending ({self.max_pending}) must be at least streams ({streams})")
        det_opts = dict(detector_options or {})
        if callable(model):
            if det_opts:
                raise ValueError("detector_options apply to a model path; a detector factory sets its own")
            make = model
        else:
            def make(threads: int) -> Detector:
                return Detector(model, threads=threads, **det_opts)
        self.pipelines = [GraspPipeline(make(threads_per_stream), **pipeline_options) for _ in range(streams)]
        # a pipeline is used by one frame at a time: the session is thread-safe, the camera warning state is not
        self._free: queue.Queue[GraspPipeline] = queue.Queue()
        for p in self.pipelines:
            self._free.put(p)
        self._pool = ThreadPoolExecutor(max_workers=streams, thread_name_prefix="edgegrasp-stream")

    @property
    def info(self):
        return self.pipelines[0].info

    def _run_one(self, color: np.ndarray, depth: np.ndarray | None, name: str | None, kw: dict) -> FrameResult:
        pipe = self._free.get()
        try:
            return pipe.run(color, depth, name=name, **kw)
        finally:
            self._free.put(pipe)

    @staticmethod
    def _unpack(frame: FrameLike, kw: dict) -> tuple[np.ndarray, np.ndarray | None, str | None, dict]:
        if isinstance(frame, Frame):
            return frame.image, frame.depth, frame.name, {"color_order": frame.color, **kw}
        if isinstance(frame, np.ndarray):
            return frame, None, None, kw
        if isinstance(frame, (tuple, list)) and 1 <= len(frame) <= 3:
            color = frame[0]
            depth = frame[1] if len(frame) > 1 else None
            name = frame[2] if len(frame) > 2 else None
            return color, depth, name, kw
        raise TypeError(f"a frame is a source Frame, an image or a (color, depth[, name]) tuple, "
                        f"got {type(frame).__name__}")

    def map(self, frames: Iterable[FrameLike], **run_options: Any) -> Iterator[FrameResult]:
        """FrameResults for `frames`, in their order; run_options (color_order, conf, iou) go to every run.

        A frame that fails raises FrameError (with its index) when its turn comes; frames after it that were
        already submitted are finished and dropped, nothing later is submitted.
        """
        pending: deque[tuple[int, str | None, Future]] = deque()
        it = iter(frames)
        index = 0
        exhausted = False
        try:
            while True:
                while not exhausted and len(pending) < self.max_pending:
                    try:
                        frame = next(it)
                    except StopIteration:
                        exhausted = True
                        break
                    color, depth, name, kw = self._unpack(frame, run_options)
                    pending.append((index, name, self._pool.submit(self._run_one, color, depth, name, kw)))
                    index += 1
                if not pending:
                    return
                i, name, fut = pending.popleft()
                try:
                    yield fut.result()
                except Exception as e:  # noqa: BLE001 - re-raised with the frame's position
                    raise FrameError(i, name, e) from e
        finally:
            for _, _, fut in pending:
                fut.cancel()
            for _, _, fut in pending:
                if not fut.cancelled():
                    fut.exception()  # wait: no worker keeps running after map() is left

    def run_all(self, frames: Iterable[FrameLike], **run_options: Any) -> list[FrameResult]:
        return list(self.map(frames, **run_options))

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "StreamPipeline":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


__all__ = ["FrameError", "StreamPipeline"]
