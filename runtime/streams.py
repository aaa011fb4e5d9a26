"""Several pipelines side by side: frame-level parallelism for throughput on a small CPU.

One GraspPipeline with 2 onnxruntime threads leaves cores idle: the convolutions
of a 0.6 M model at 416x416 do not split well over threads, and letterbox, NMS
and grasp extraction run on one core while the other waits. N pipelines with
their own single-thread sessions, each taking the next frame, keep every core
busy: throughput rises, and each frame's latency is that of a one-thread
pipeline.

Workers are processes by default. Grasp extraction is many small numpy and
Python steps that hold the GIL, so pipelines in threads of one process take
turns for much of each frame: measured on the 2-core CPU (INT8, 416x416, real
scenes), one 1-thread pipeline ran 37-41 FPS, two in threads 39-43 FPS, two in
processes 59-72 FPS. A process worker costs its start-up (imports and the
session, about a second, paid at construction and on the first frames) and a
copy of each frame and result through a pipe (well under a millisecond at
416x416). workers="threads" remains for a model factory that cannot be pickled
(a detector built in the caller, a test double).

Results come back in the order the frames went in. At most `max_pending`
frames are in flight, so a long video or a camera does not pile up in memory.
Each frame goes to the worker with the fewest frames in flight, not in turns:
frames differ in cost (a cluttered table has many grasps to fit), and in turns
a worker that drew the heavy ones held up the others.
Use it where frames queue up (a video, a batch of images, a camera faster than
the pipeline); for the lowest latency on one frame at a time use GraspPipeline
with all threads.

Process workers are started with the "spawn" method (no fork of a process
that holds onnxruntime thread pools), so a script that builds a StreamPipeline
at import time needs the usual `if __name__ == "__main__":` guard.
"""

from __future__ import annotations

import dataclasses
import functools
import multiprocessing
import multiprocessing.connection
import os
import pickle
import queue
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from multiprocessing import shared_memory
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from edgegrasp.runtime.detector import Detector
from edgegrasp.runtime.pipeline import FrameResult, GraspPipeline
from edgegrasp.runtime.sources import Frame

FrameLike = Any  # a source Frame (open_source), a colour image, or a (colour, depth[, name]) tuple
WORKERS = ("processes", "threads")


class FrameError(RuntimeError):
    """A frame failed in a worker; `index` is its position in the input."""

    def __init__(self, index: int, name: str | None, error: BaseException):
        where = f"frame {index}" + (f" ({name})" if name else "")
        super().__init__(f"{where}: {type(error).__name__}: {error}")
        self.index, self.name, self.error = index, name, error


def _open_detector(model: str, options: dict[str, Any], threads: int) -> Detector:
    return Detector(model, threads=threads, **options)


def _stream_pipeline(make: Callable[[int], Detector], threads: int, pipeline_options: dict[str, Any]) -> GraspPipeline:
    """One stream's pipeline: its detector on `threads`, and OpenCV on as many (unless the options say
    otherwise), so that it does not spread over the other streams' cores."""
    return GraspPipeline(make(threads), **{"opencv_threads": threads, **pipeline_options})


# -- process workers: one pipeline per process, fed through its own pipe ------------------------------

_SHM_CACHE = 64  # slot attachments a worker keeps open (the parent has at most max_pending slots at a time)


def _frame_arrays(packed: tuple, cache: dict) -> list[np.ndarray | None]:
    """The frame's arrays: views of the parent's shared-memory slot, or the pickled arrays themselves."""
    kind, payload = packed
    if kind == "raw":
        return list(payload)
    slot, layout = payload
    shm = cache.get(slot)
    if shm is None:
        if len(cache) >= _SHM_CACHE:  # a slot the parent replaced by a bigger one: let go of the oldest
            cache.pop(next(iter(cache))).close()
        shm = cache[slot] = shared_memory.SharedMemory(name=slot)
    return [None if a is None else np.ndarray(a[1], np.dtype(a[2]), shm.buf, a[0]) for a in layout]


def _sendable(e: BaseException) -> BaseException:
    try:
        pickle.loads(pickle.dumps(e))
        return e
    except Exception:  # noqa: BLE001 - an exception that does not survive pickling: keep its text
        return RuntimeError(f"{type(e).__name__}: {e}")


def _worker_main(conn, make: Callable[[int], Detector], threads: int, pipeline_options: dict[str, Any]) -> None:
    """A worker process: build the pipeline, say ("ready", info) or ("error", exc), then run frames until None.

    Frames come in order on `conn` and their results go back in the same order, one reply per frame.
    """
    cache: dict[str, shared_memory.SharedMemory] = {}
    try:
        pipeline = _stream_pipeline(make, threads, pipeline_options)
        pipeline.warmup()
        conn.send(("ready", pipeline.info))
    except BaseException as e:  # noqa: BLE001 - handed to the parent, which raises it
        conn.send(("error", _sendable(e)))
        return
    try:
        while True:
            try:
                msg = conn.recv()
            except EOFError:  # the parent is gone
                return
            if msg is None:
                return
            packed, name, kw = msg
            color = depth = None
            try:
                color, depth = _frame_arrays(packed, cache)
                # the slot's views stay valid during this call: the parent reuses a slot only after its reply
                conn.send(("ok", pipeline.run(color, depth, name=name, **kw)))
            except Exception as e:  # noqa: BLE001 - the frame's error, raised in the parent as FrameError
                conn.send(("error", _sendable(e)))
            del color, depth  # no view of a slot outlives its frame (a mapping with views cannot be closed)
    finally:
        for shm in cache.values():
            try:
                shm.close()
            except BufferError:  # a view still alive (an error mid-frame): the mapping goes with the process
                pass


class _Worker:
    """The parent's handle on one worker process and its pipe; the worker answers its frames in the order sent."""

    def __init__(self, ctx, make, threads: int, pipeline_options: dict[str, Any]) -> None:
        self.sent: deque[tuple[int, str | None]] = deque()  # (frame key, slot) sent, reply not yet received
        self.alive = True
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_worker_main, args=(child, make, threads, pipeline_options),
                                   name="edgegrasp-stream", daemon=True)
        self.process.start()
        child.close()  # only the worker holds that end now: its exit shows here as EOF

    def receive(self) -> tuple[str, Any]:
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            self.process.join(1.0)
            raise RuntimeError(f"stream worker process {self.process.pid} exited "
                               f"(exit code {self.process.exitcode})") from None

    def stop(self) -> None:
        try:
            self.conn.send(None)
        except (OSError, ValueError):
            pass
        self.process.join(5.0)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(5.0)
        self.conn.close()


class _FrameSlots:
    """Shared-memory buffers that carry frames to the process workers without pickling the pixels.

    A frame is copied once into a free slot (grown when a bigger frame comes), the worker maps the
    slot and reads it in place. A slot is handed out again only after its frame's result is back.
    """

    ALIGN = 64

    def __init__(self) -> None:
        self._free: list[shared_memory.SharedMemory] = []
        self._all: dict[str, shared_memory.SharedMemory] = {}

    def pack(self, arrays: list[Any]) -> tuple[tuple, str | None]:
        """(what the worker gets, the slot to release afterwards)."""
        arrs = [None if a is None else np.asarray(a) for a in arrays]
        if any(a is not None and (a.dtype.hasobject or a.dtype.kind in "USV") for a in arrs):
            return ("raw", arrs), None  # not plain numbers: let the pipeline refuse it, as it would in-process
        layout, size = [], 0
        for a in arrs:
            if a is None:
                layout.append(None)
                continue
            layout.append((size, a.shape, a.dtype.str))
            size += -(-a.nbytes // self.ALIGN) * self.ALIGN
        shm = self._take(max(size, 1))
        for a, lay in zip(arrs, layout):
            if a is not None:
                np.copyto(np.ndarray(a.shape, a.dtype, shm.buf, lay[0]), a)
        return ("shm", (shm.name, layout)), shm.name

    def _take(self, size: int) -> shared_memory.SharedMemory:
        for i, shm in enumerate(self._free):
            if shm.size >= size:
                return self._free.pop(i)
        if self._free:  # too small for this frame: replace the smallest free slot
            old = min(self._free, key=lambda m: m.size)
            self._free.remove(old)
            self._drop(old)
        shm = shared_memory.SharedMemory(create=True, size=size)
        self._all[shm.name] = shm
        return shm

    def release(self, name: str | None) -> None:
        if name is not None and name in self._all:
            self._free.append(self._all[name])

    def _drop(self, shm: shared_memory.SharedMemory) -> None:
        self._all.pop(shm.name, None)
        shm.close()
        shm.unlink()

    def close(self) -> None:
        for shm in list(self._all.values()):
            self._drop(shm)
        self._free.clear()


class StreamPipeline:
    """`streams` GraspPipelines, `threads_per_stream` onnxruntime threads each (default: cores // streams).

    model: an exported .onnx path, or a callable threads -> Detector (a peer adapter, say) called once per
    stream; with process workers it must pickle (a module-level function or a functools.partial of one).
    workers: "processes" (default; no shared GIL) or "threads".

    pipeline_options go to every GraspPipeline (camera, cam_to_robot, grasp_params, gripper, grasps,
    plan_options, opencv_threads: by default the stream's threads); detector_options to every Detector (providers, conf, iou, max_det, multi_label).
    A model or option that does not load raises here, with the error the pipeline itself would raise.
    """

    def __init__(
        self,
        model: str | os.PathLike | Callable[[int], Detector],
        streams: int = 2,
        threads_per_stream: int | None = None,
        max_pending: int | None = None,
        detector_options: dict[str, Any] | None = None,
        workers: str = "processes",
        **pipeline_options: Any,
    ) -> None:
        if not isinstance(streams, int) or streams < 1:
            raise ValueError(f"streams must be an integer >= 1, got {streams!r}")
        if threads_per_stream is None:
            threads_per_stream = max(1, (os.cpu_count() or 1) // streams)
        if threads_per_stream < 1:
            raise ValueError(f"threads_per_stream must be >= 1, got {threads_per_stream!r}")
        if workers not in WORKERS:
            raise ValueError(f"workers must be one of {', '.join(WORKERS)}, got {workers!r}")
        self.streams, self.threads_per_stream, self.workers = streams, threads_per_stream, workers
        # processes: deeper, so a worker never waits on the pipe for its next frame (8 beat 4 for 2 streams)
        self.max_pending = max_pending or (4 if workers == "processes" else 2) * streams
        if self.max_pending < streams:
            raise ValueError(f"max_pending ({self.max_pending}) must be at least streams ({streams})")
        det_opts = dict(detector_options or {})
        if callable(model):
            if det_opts:
                raise ValueError("detector_options apply to a model path; a detector factory sets its own")
            make = model
        else:
            make = functools.partial(_open_detector, os.fspath(model), det_opts)
        self.pipelines: list[GraspPipeline] = []  # the thread workers' pipelines (process workers keep their own)
        self._pool: ThreadPoolExecutor | None = None
        self._workers: list[_Worker] = []
        self._slots: _FrameSlots | None = None
        self._next = 0  # where the search for the least busy process worker starts (ties go round)
        self._key = 0  # the next frame key of the process workers
        self._done: dict[int, tuple[str, Any]] = {}  # process workers' replies, by frame key, not yet handed out
        if workers == "threads":
            self.pipelines = [_stream_pipeline(make, threads_per_stream, pipeline_options) for _ in range(streams)]
            for p in self.pipelines:
                p.warmup()
            # a pipeline is used by one frame at a time: the session is thread-safe, the camera warning state is not
            self._free: queue.Queue[GraspPipeline] = queue.Queue()
            for p in self.pipelines:
                self._free.put(p)
            self._pool = ThreadPoolExecutor(max_workers=streams, thread_name_prefix="edgegrasp-stream")
            self._info = self.pipelines[0].info
            return
        try:
            pickle.dumps((make, pipeline_options))
        except Exception as e:  # noqa: BLE001 - any pickling failure means the same thing here
            raise TypeError(f"process workers need a model path or a picklable detector factory and options "
                            f"({type(e).__name__}: {e}); pass workers='threads' for this one") from None
        ctx = multiprocessing.get_context("spawn")
        try:
            self._workers = [_Worker(ctx, make, threads_per_stream, pipeline_options) for _ in range(streams)]
            replies = [w.receive() for w in self._workers]  # every worker has loaded the model, or says why not
            for kind, value in replies:
                if kind == "error":
                    raise value
            self._info = replies[0][1]
            self._slots = _FrameSlots()
        except BaseException:
            self.close()
            raise

    @property
    def info(self):
        return self._info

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

    # A frame in flight is a Future (threads) or a frame key (processes); the methods below are all that
    # differs between the two. Process replies are collected from whichever worker answers first and
    # handed out in frame order.

    def _submit(self, color: Any, depth: Any, name: str | None, kw: dict) -> Any:
        if self._pool is not None:
            return self._pool.submit(self._run_one, color, depth, name, kw)
        self._collect(timeout=0.0)  # replies already waiting: a worker that has finished is not busy
        n = len(self._workers)
        alive = [k for k in ((self._next + d) % n for d in range(n)) if self._workers[k].alive]
        if not alive:
            raise RuntimeError("every stream worker process has exited")
        k = min(alive, key=lambda w: len(self._workers[w].sent))
        worker = self._workers[k]
        packed, slot = self._slots.pack([color, depth])
        try:
            worker.conn.send((packed, name, kw))
        except BaseException:
            self._slots.release(slot)
            raise
        key, self._key = self._key, self._key + 1
        worker.sent.append((key, slot))
        self._next = (k + 1) % n
        return key

    def _ready(self, handle: Any) -> bool:
        return isinstance(handle, Future) or handle in self._done

    def _collect(self, timeout: float | None = None) -> None:
        """Wait (up to `timeout` s; None: until one does) for the process workers to answer; take one reply
        from each worker that has."""
        busy = {w.conn: w for w in self._workers if w.sent}
        if not busy:
            return
        for conn in multiprocessing.connection.wait(list(busy), timeout):
            w = busy[conn]
            try:
                reply = w.receive()
            except RuntimeError as e:  # the worker is gone: so are the replies to all its frames
                w.alive = False  # the others take the frames from now on
                for key, slot in w.sent:
                    self._done[key] = ("error", e)
                    self._slots.release(slot)
                w.sent.clear()
                continue
            key, slot = w.sent.popleft()
            self._slots.release(slot)
            self._done[key] = reply

    def _result(self, handle: Any) -> FrameResult:
        if isinstance(handle, Future):
            return handle.result()
        kind, value = self._done.pop(handle)
        if kind == "error":
            raise value
        return value

    def _abandon(self, handles: list[Any]) -> None:
        """Frames in flight when map() is left: none is still running afterwards, and each pipe is back in step."""
        futures = [h for h in handles if isinstance(h, Future)]
        for f in futures:
            f.cancel()
        for f in futures:
            if not f.cancelled():
                f.exception()
        while any(w.sent for w in self._workers):
            self._collect()
        for h in handles:
            if not isinstance(h, Future):
                self._done.pop(h, None)

    def map(self, frames: Iterable[FrameLike], **run_options: Any) -> Iterator[FrameResult]:
        """FrameResults for `frames`, in their order; run_options (color_order, conf, iou) go to every run.

        A frame that fails raises FrameError (with its index) when its turn comes; frames after it that were
        already submitted are finished and dropped, nothing later is submitted.
        """
        pending: deque[tuple[int, str | None, Any]] = deque()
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
                    pending.append((index, name, self._submit(color, depth, name, kw)))
                    index += 1
                if not pending:
                    return
                i, name, handle = pending[0]
                if not self._ready(handle):
                    self._collect()
                    continue
                pending.popleft()
                try:
                    res = self._result(handle)
                except Exception as e:  # noqa: BLE001 - re-raised with the frame's position
                    raise FrameError(i, name, e) from e
                yield res
        finally:
            self._abandon([h for _, _, h in pending])

    def run_all(self, frames: Iterable[FrameLike], **run_options: Any) -> list[FrameResult]:
        return list(self.map(frames, **run_options))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        for w in self._workers:
            w.stop()
        self._workers = []
        if self._slots is not None:
            self._slots.close()
            self._slots = None

    def __enter__(self) -> "StreamPipeline":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class StagedPipeline:
    """One stream of frames in two stages on two cores: detection (letterbox, inference, NMS) in a
    worker process, and grasp extraction, 3-D and the pick plan here, on each frame while the worker
    detects the next ones.

    Why: one GraspPipeline runs its stages one after the other, so while it fits grasps the core that
    shared the inference waits; here both stages run at once. Measured on the 2-core CPU (INT8,
    416x416, seed 5000's 300 scenes in eight passes, grasps identical to one pipeline's): 83-107
    frames/s against 60-78 for one pipeline in the same runs; the median detection's extraction
    0.85-1.12 ms against 0.77-1.06 (the detector on the other core slows the grasp code a little).
    The cost is latency: each frame waits for a one-thread inference, and with frames queued (the
    three in flight) 25-35 ms from hand-over to result against 12-14 for one pipeline.

    Against StreamPipeline (whole frames in parallel): fewer frames per second where frames queue
    up, but one copy of the grasp side (its models and sessions) and each frame's grasps in this
    process, where the caller's camera, transform and grasp settings live.

    model: an exported .onnx path, or a picklable callable threads -> Detector (as StreamPipeline);
    detector_threads: the worker's onnxruntime threads (default 1: the other core is this one's);
    max_pending: frames in flight (default 3: the worker never waits for its next frame);
    detector_options go to the Detector (conf, iou, max_det, ...); pipeline_options to this process's
    GraspPipeline (camera, cam_to_robot, grasp_params, gripper, plan_options, opencv_threads).
    Frames: as StreamPipeline (source Frames, images, (color, depth[, name]) tuples); only the colour
    image goes to the worker, the depth stays here. Results come in order; a frame that fails raises
    FrameError with its index when its turn comes.
    """

    def __init__(
        self,
        model: str | os.PathLike | Callable[[int], Detector],
        detector_threads: int = 1,
        max_pending: int = 3,
        detector_options: dict[str, Any] | None = None,
        **pipeline_options: Any,
    ) -> None:
        if "grasps" in pipeline_options:
            raise ValueError("a StagedPipeline is its grasp stage: for detection alone use a GraspPipeline or "
                             "StreamPipeline with grasps=False")
        self._detect = StreamPipeline(model, streams=1, threads_per_stream=detector_threads, max_pending=max_pending,
                                      detector_options=detector_options, grasps=False, opencv_threads=detector_threads)
        try:
            self.grasp_pipeline = GraspPipeline(self._detect.info, **pipeline_options)
            self.grasp_pipeline.warmup()
        except BaseException:
            self._detect.close()
            raise

    @property
    def info(self):
        return self._detect.info

    def map(self, frames: Iterable[FrameLike], **run_options: Any) -> Iterator[FrameResult]:
        """FrameResults for `frames`, in their order; run_options (color_order, conf, iou) go to every
        frame's detection."""
        kept: deque[tuple[np.ndarray, Any, str | None]] = deque()  # frames sent to detection, oldest first

        def to_detection() -> Iterator[Any]:
            for frame in frames:
                color, depth, name, _ = StreamPipeline._unpack(frame, {})
                kept.append((color, depth, name))
                # the worker gets the colour image (and the frame's channel order) only
                yield dataclasses.replace(frame, depth=None) if isinstance(frame, Frame) else (color, None, name)

        for index, res in enumerate(self._detect.map(to_detection(), **run_options)):
            color, depth, name = kept.popleft()
            try:
                yield self.grasp_pipeline.finish(color, depth, res.detections, res.timings, name)
            except Exception as e:  # noqa: BLE001 - as StreamPipeline: raised with the frame's position
                raise FrameError(index, name, e) from e

    def run_all(self, frames: Iterable[FrameLike], **run_options: Any) -> list[FrameResult]:
        return list(self.map(frames, **run_options))

    def close(self) -> None:
        self._detect.close()

    def __enter__(self) -> "StagedPipeline":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


__all__ = ["WORKERS", "FrameError", "StagedPipeline", "StreamPipeline"]
