"""StreamPipeline: N single-thread pipelines side by side give the sequential pipeline's results, in order,
with worker processes (the default) and with worker threads. StagedPipeline: detection in a worker
process and grasps in this one give the same results, in order."""

from __future__ import annotations

import functools
import multiprocessing
import os
import threading
from multiprocessing import shared_memory
from pathlib import Path

import cv2
import numpy as np
import pytest

from edgegrasp.runtime import Detector, FrameError, GraspPipeline, ModelLoadError, StagedPipeline, StreamPipeline, open_source
from edgegrasp.runtime.preprocess import letterbox_transform


def _scenes(n: int) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """Frames that differ: the plate moves, so a result handed back out of order would show."""
    out = []
    for i in range(n):
        img = np.full((160, 200, 3), 30, np.uint8)
        cv2.circle(img, (100, 80), 30, (220, 220, 220), -1, cv2.LINE_AA)
        cv2.putText(img, str(i), (5, 150), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (90, 90, 90), 1)
        out.append((img, np.full((160, 200), 400 + 10 * i, np.uint16), f"frame{i}.png"))
    return out


@pytest.fixture
def plate_model(make_model, rows_to_preds):
    t = letterbox_transform((160, 200), (64, 64))
    x1, y1, x2, y2 = t.to_input([[64, 44, 136, 116]])[0]
    return make_model(rows_to_preds([((x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1, 0.95, 0, 1.0)], anchors=4))


@pytest.mark.parametrize("workers", ["processes", "threads"])
def test_results_match_the_sequential_pipeline_in_order(plate_model, workers):
    frames = _scenes(9)
    seq = GraspPipeline(Detector(plate_model, threads=1))
    want = [seq.run(c, d, name=n) for c, d, n in frames]
    with StreamPipeline(plate_model, streams=3, threads_per_stream=1, max_pending=4, workers=workers) as sp:
        if workers == "threads":
            assert len(sp.pipelines) == 3 and all(p.detector.threads == 1 for p in sp.pipelines)
        assert sp.info.names == seq.info.names
        got = sp.run_all(frames)
        assert sp.run_all([]) == []
        only_color = sp.run_all(c for c, _, _ in frames[:2])  # images alone: no depth, no name
    assert [r.name for r in got] == [n for _, _, n in frames]
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g.detections.xyxy, w.detections.xyxy)
        assert g.grasps[0].ok and (g.grasps[0].u, g.grasps[0].v) == (w.grasps[0].u, w.grasps[0].v)
        assert g.grasps[0].depth_m == pytest.approx(w.grasps[0].depth_m)  # each frame kept its own depth
        assert g.pick_order == w.pick_order == [0]
        assert set(g.timings) == set(w.timings)
    assert [round(r.grasps[0].depth_m * 1000) for r in got] == [400 + 10 * i for i in range(9)]
    assert only_color[0].grasps[0].depth_m is None and only_color[0].name is None


@pytest.mark.parametrize("workers", ["processes", "threads"])
def test_source_frames_and_bounded_prefetch(plate_model, tmp_path, workers):
    for c, _, n in _scenes(5):
        cv2.imwrite(str(tmp_path / n), c)
    pulled = []

    def counting(source):
        for f in source:
            pulled.append(f.name)
            yield f

    with StreamPipeline(plate_model, streams=2, threads_per_stream=1, max_pending=2, workers=workers) as sp, \
            open_source(str(tmp_path)) as src:
        it = sp.map(counting(src))
        first = next(it)
        assert first.name == "frame0.png" and len(pulled) <= 3  # never more than max_pending ahead
        rest = list(it)
    assert [r.name for r in rest] == [f"frame{i}.png" for i in range(1, 5)]


@pytest.mark.parametrize("workers", ["processes", "threads"])
def test_a_bad_frame_names_its_index_and_stops_the_stream(plate_model, workers):
    frames = _scenes(6)
    bad = (frames[0][0], np.zeros((10, 10), np.uint16), "broken.png")  # depth of the wrong size
    submitted = []

    def feed():
        for i, f in enumerate(frames[:2] + [bad] + frames[2:]):
            submitted.append(i)
            yield f

    with StreamPipeline(plate_model, streams=2, threads_per_stream=1, max_pending=2, workers=workers) as sp:
        it = sp.map(feed())
        assert [next(it).name, next(it).name] == ["frame0.png", "frame1.png"]
        with pytest.raises(FrameError) as e:
            next(it)
        assert e.value.index == 2 and e.value.name == "broken.png" and "frame 2 (broken.png)" in str(e.value)
        assert "depth" in str(e.value)
        assert max(submitted) <= 4  # bounded look-ahead: the rest of the stream was never pulled
        assert [r.name for r in sp.run_all(frames[:2])] == ["frame0.png", "frame1.png"]  # still usable
        with pytest.raises(FrameError, match="frame 0"):
            sp.run_all([np.zeros((4, 4, 3), object)])  # not numbers: the pipeline's own error, not a crash
        assert len(sp.run_all(frames[:3])) == 3
    with pytest.raises(TypeError, match="source Frame, an image"):
        with StreamPipeline(plate_model, streams=1, workers=workers) as sp:
            sp.run_all(["not a frame"])


def test_workers_run_concurrently_and_arguments_are_checked(plate_model, monkeypatch):
    seen: set[str] = set()
    barrier = threading.Barrier(2, timeout=10)
    real = GraspPipeline.run

    def run(self, *a, **k):
        seen.add(threading.current_thread().name)
        barrier.wait()  # both workers must be inside run() at once, else this times out
        return real(self, *a, **k)

    monkeypatch.setattr(GraspPipeline, "run", run)
    with StreamPipeline(plate_model, streams=2, threads_per_stream=1, workers="threads") as sp:
        assert len(sp.run_all(_scenes(4))) == 4
    assert len(seen) == 2
    for kw in ({"streams": 0}, {"streams": 2, "threads_per_stream": 0}, {"streams": 3, "max_pending": 2},
               {"workers": "fibres"}):
        with pytest.raises(ValueError):
            StreamPipeline(plate_model, **kw)


def test_process_workers_take_frames_when_free_not_in_turn(plate_model, tmp_path, monkeypatch):
    """Heavy frames at every even index: in strict turns one worker would get them all while the other
    idled; a frame goes to the worker with the fewest frames in flight, so both take heavy frames."""
    monkeypatch.syspath_prepend(str(Path(__file__).parent))  # the spawned workers import `paced` too
    import paced

    log = tmp_path / "ran.txt"
    frames = []
    for i, (img, depth, name) in enumerate(_scenes(8)):
        img = img.copy()
        img[0, 0, 0] = 250 if i % 2 == 0 else 0  # ms of extra work
        img[0, 1, 0] = i
        frames.append((img, depth, name))
    with StreamPipeline(functools.partial(paced.make, plate_model, str(log)), streams=2, threads_per_stream=1,
                        max_pending=4) as sp:
        got = sp.run_all(frames)
    assert [r.name for r in got] == [n for _, _, n in frames]  # still in order
    ran: dict[str, set[int]] = {}
    for line in log.read_text().split("\n"):
        if line:
            pid, i = line.split()
            if int(i) < 8:  # not the warm-up frame
                ran.setdefault(pid, set()).add(int(i))
    assert len(ran) == 2 and set().union(*ran.values()) == set(range(8))
    heavy = [{i for i in idx if i % 2 == 0} for idx in ran.values()]
    assert all(heavy), ran  # each worker ran some of the heavy frames


def test_a_worker_that_dies_fails_its_frames_and_the_others_go_on(plate_model, tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).parent))
    import paced

    before = _spawned()
    frames = [(img.copy(), depth, name) for img, depth, name in _scenes(6)]
    frames[2][0][0, 0, 1] = 1  # its worker exits while running it
    with StreamPipeline(functools.partial(paced.make, plate_model, str(tmp_path / "ran.txt")), streams=2,
                        threads_per_stream=1, max_pending=4) as sp:
        it = sp.map(frames)
        assert [next(it).name, next(it).name] == ["frame0.png", "frame1.png"]
        with pytest.raises(FrameError) as e:
            next(it)
        assert e.value.index == 2 and "exited (exit code 3)" in str(e.value)
        assert [r.name for r in sp.run_all(frames[3:])] == ["frame3.png", "frame4.png", "frame5.png"]  # on the other
        frames[4][0][0, 0, 1] = 1
        with pytest.raises(FrameError, match="exited"):
            sp.run_all(frames[4:5])
        with pytest.raises(RuntimeError, match="every stream worker process has exited"):
            sp.run_all(frames[:1])
    assert not (_spawned() - before)  # nothing hangs and nothing is left behind


def _spawned() -> set[int]:
    return {p.pid for p in multiprocessing.active_children() if p.name == "edgegrasp-stream"}


def test_process_workers_are_separate_processes_and_leave_nothing_behind(plate_model):
    before = _spawned()
    frames = _scenes(6)
    big = (np.full((320, 400, 3), 30, np.uint8), np.full((320, 400), 500, np.uint16), "big.png")
    with StreamPipeline(plate_model, streams=2, threads_per_stream=1) as sp:
        pids = _spawned() - before
        assert len(pids) == 2 and os.getpid() not in pids
        got = sp.run_all(frames[:3] + [big] + frames[3:])  # a bigger frame grows a slot mid-stream
        slots = list(sp._slots._all)
        assert slots and len(slots) <= sp.max_pending
    assert [r.name for r in got] == ["frame0.png", "frame1.png", "frame2.png", "big.png",
                                     "frame3.png", "frame4.png", "frame5.png"]
    assert got[3].image_size == (400, 320) and got[4].grasps[0].depth_m == pytest.approx(0.43)
    assert not (_spawned() & pids)  # the workers exited
    for name in slots:  # and the frames' shared memory is gone
        with pytest.raises(FileNotFoundError):
            shared_memory.SharedMemory(name=name)


def test_process_workers_report_a_bad_model_and_an_unpicklable_factory(plate_model, tmp_path):
    bad = tmp_path / "truncated.onnx"
    bad.write_bytes(plate_model.read_bytes()[:200])
    with pytest.raises(ModelLoadError, match="truncated.onnx"):
        StreamPipeline(bad, streams=2)
    with pytest.raises(TypeError, match="workers='threads'"):
        StreamPipeline(lambda t: Detector(plate_model, threads=t), streams=2)
    # a partial of a module-level callable pickles: the benchmark's peer factories go this way
    with StreamPipeline(functools.partial(Detector, plate_model), streams=2, threads_per_stream=1) as sp:
        assert sp.run_all(_scenes(2))[1].grasps[0].ok


def test_staged_pipeline_detects_in_a_worker_and_fits_here_with_the_sequential_results(plate_model, monkeypatch):
    frames = _scenes(7)
    seq = GraspPipeline(Detector(plate_model, threads=1))
    want = [seq.run(c, d, name=n) for c, d, n in frames]
    fitted_here: list[int] = []
    real = GraspPipeline.finish

    def finish(self, *a, **k):
        fitted_here.append(os.getpid())
        return real(self, *a, **k)

    monkeypatch.setattr(GraspPipeline, "finish", finish)  # this process's class: the worker keeps its own
    before = _spawned()
    with StagedPipeline(plate_model, max_pending=2) as sp:
        workers = _spawned() - before
        assert len(workers) == 1 and os.getpid() not in workers
        assert sp.info.names == seq.info.names and sp.grasp_pipeline.detector is None
        got = sp.run_all(frames)
        only_color = sp.run_all(c for c, _, _ in frames[:2])
    assert fitted_here == [os.getpid()] * 9
    assert [r.name for r in got] == [n for _, _, n in frames]
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g.detections.xyxy, w.detections.xyxy)
        assert repr(g.grasps) == repr(w.grasps) and g.pick_order == w.pick_order == [0]
        assert set(g.timings) == set(w.timings) and g.timings["inference_ms"] > 0
    assert [round(r.grasps[0].depth_m * 1000) for r in got] == [400 + 10 * i for i in range(7)]  # depth stayed here
    assert only_color[0].grasps[0].depth_m is None
    assert not (_spawned() & workers)  # the detection worker exited


def test_staged_pipeline_names_a_bad_frame_and_a_grasp_stage_needs_detections(plate_model, tmp_path):
    frames = _scenes(4)
    bad = (frames[0][0], np.zeros((10, 10), np.uint16), "broken.png")  # depth of the wrong size: the grasp side's check
    with StagedPipeline(plate_model) as sp:
        it = sp.map(frames[:2] + [bad] + frames[2:])
        assert [next(it).name, next(it).name] == ["frame0.png", "frame1.png"]
        with pytest.raises(FrameError) as e:
            next(it)
        assert e.value.index == 2 and "broken.png" in str(e.value) and "depth" in str(e.value)
        for c, _, n in frames[:2]:  # source Frames keep their channel order on the way to the worker
            cv2.imwrite(str(tmp_path / n), c)
        with open_source(str(tmp_path)) as src:
            assert [r.grasps[0].ok for r in sp.map(src)] == [True, True]
    with pytest.raises(ValueError, match="grasp stage"):
        StagedPipeline(plate_model, grasps=False)
    grasp_only = GraspPipeline(Detector(plate_model).info)
    with pytest.raises(RuntimeError, match="finish"):
        grasp_only.run(frames[0][0])
    full = GraspPipeline(Detector(plate_model, threads=1)).run(frames[0][0], frames[0][1])
    done = grasp_only.finish(frames[0][0], frames[0][1], full.detections, full.timings)
    assert repr(done.grasps) == repr(full.grasps) and done.timings["inference_ms"] == full.timings["inference_ms"]
