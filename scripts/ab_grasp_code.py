"""Time two versions of the grasp code in one process: this checkout's against another's.

On a shared machine whole-process runs a few seconds apart differ by up to 1.3x with identical
code, so two versions of the fitters can only be compared interleaved. This loads the other
checkout's `grasp/kernels.py`, `grasp/shapes.py` and `grasp/cvcompat.py` as modules of their own,
beside this package's, and swaps them into extraction (`extract` and every module that calls the kernels)
detection by detection. A and B take turns going first. Each detection keeps its fastest of --repeat runs.

The dishes are those of `bench_grasp.py` with truth boxes: fully visible, not touching the
border. The script prints whether every grasp is identical (a pure speed change must say
"identical"), the all-shape and per-shape medians of both, and B / A.

    .venv/bin/python scripts/ab_grasp_code.py --ref ../old-checkout --scenes 300 --seed 5000 --cache DIR

Only kernels.py, shapes.py and cvcompat.py (the OpenCV wrappers the fitters call) come from --ref.
The rest of the grasp code (extract.py, the crop networks, params) is this checkout's for both, so a
change elsewhere is not compared.

With --pipeline MODEL the same two versions run inside the whole pipeline instead (GraspPipeline:
letterbox, inference on 2 threads, NMS, grasps with the detector's boxes, pick plan): every scene's
frame goes through it once with each version, which first alternating frame by frame, twice over.
A detection costs more there than back to back (inference between frames takes the caches), and
that is the time a robot sees: the script prints the median detection's extraction time
(`FrameResult.grasp_ms_each`) and the mean frame time of each version, and whether every frame's
grasps are identical.

    .venv/bin/python scripts/ab_grasp_code.py --ref ../old-checkout --scenes 300 --cache DIR \
        --pipeline weights/yolo-gs-relu-synth_int8.onnx
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_grasp as B  # noqa: E402

from edgegrasp.grasp import CameraIntrinsics, GraspParams  # noqa: E402
from edgegrasp.grasp import crop_net, depth, stick_net  # noqa: E402
from edgegrasp.grasp import extract as ex  # noqa: E402
from edgegrasp.grasp import kernels as kernels_b  # noqa: E402
from edgegrasp.grasp import shapes as shapes_b  # noqa: E402


def _no_disk_cache(module) -> None:
    """Compile the module's kernels without writing numba's disk cache. With two copies of the kernels in
    one process, an overload compiled here can refer to the other copy's module, and a later process
    that loads it from the cache fails with "No module named 'edgegrasp_ref_kernels'"."""
    try:
        from numba.core.caching import NullCache
    except ImportError:  # no numba: nothing is compiled
        return
    for v in vars(module).values():
        if hasattr(v, "py_func") and hasattr(v, "_cache"):
            v._cache = NullCache()


def load_reference(grasp_dir: Path) -> tuple:
    """The other checkout's kernels and shapes modules. Its shapes and cvcompat modules import
    `edgegrasp.grasp.kernels` (and shapes `edgegrasp.grasp.cvcompat`), so those names point at its
    own while they load."""
    for name in ("kernels.py", "shapes.py", "cvcompat.py"):
        if not (grasp_dir / name).is_file():
            raise SystemExit(f"--ref: {grasp_dir / name} not found")
    import edgegrasp.grasp as G

    def load(name: str, path: Path):
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
        return mod

    k = load("edgegrasp_ref_kernels", grasp_dir / "kernels.py")
    for mod in (k, G.kernels):
        _no_disk_cache(mod)
    saved = G.kernels, G.cvcompat
    G.kernels, sys.modules["edgegrasp.grasp.kernels"] = k, k
    try:
        c = load("edgegrasp_ref_cvcompat", grasp_dir / "cvcompat.py")
        G.cvcompat, sys.modules["edgegrasp.grasp.cvcompat"] = c, c
        s = load("edgegrasp_ref_shapes", grasp_dir / "shapes.py")
    finally:
        (G.kernels, G.cvcompat) = saved
        sys.modules["edgegrasp.grasp.kernels"], sys.modules["edgegrasp.grasp.cvcompat"] = saved
    return k, s


USERS = (ex, crop_net, depth, stick_net)
"""The grasp modules that call the kernels besides shapes and cvcompat (each version's shapes call their
own cvcompat, which calls their own kernels): each gets the version's kernels."""


def use(kernels, shapes) -> None:
    ex._shapes = shapes
    for m in USERS:
        m.kernels = kernels


def dishes(seeds: list[int], scenes: int, imgsz: int, cache: str | None, params: GraspParams) -> list[tuple]:
    out = []
    for start in seeds:
        for s in range(start, start + scenes):
            sc = B._render(s, imgsz, cache)
            cam = CameraIntrinsics.from_dict(sc.camera.to_dict())
            for o in sc.objects:
                box = np.asarray(o.bbox, np.float64)
                if o.fully_visible and o.occluded_fraction <= 0 and not B._touches_border(box, sc.image.shape, params):
                    out.append((sc.image, box, o.shape, sc.depth_mm, cam, o.name))
    return out


def run(args: argparse.Namespace) -> dict:
    cv2.setNumThreads(1)
    root = Path(args.ref)
    k_a, s_a = load_reference(root / "grasp" if (root / "grasp").is_dir() else root)
    versions = {"A": (k_a, s_a), "B": (kernels_b, shapes_b)}
    params = GraspParams()
    for v in versions.values():
        use(*v)
        ex.warm_up(params)
    jobs = dishes(B._seed_starts(args.seed), args.scenes, args.imgsz, args.cache, params)
    if not jobs:
        raise SystemExit("no whole dishes in those scenes")
    times = {v: [float("inf")] * len(jobs) for v in versions}
    same = 0
    for rep in range(max(1, args.repeat)):
        for i, (img, box, shape, depth, cam, cname) in enumerate(jobs):
            got = {}
            for v in (("A", "B") if (i + rep) % 2 == 0 else ("B", "A")):
                use(*versions[v])
                t0 = time.perf_counter()
                g = ex.extract_grasp(img, box, shape, depth=depth, camera=cam, params=params, class_name=cname)
                times[v][i] = min(times[v][i], (time.perf_counter() - t0) * 1e3)
                got[v] = repr(g)
            same += got["A"] == got["B"]
    use(*versions["B"])
    shapes = np.array([j[2] for j in jobs])
    res = {"dishes": len(jobs), "runs": len(jobs) * max(1, args.repeat), "identical": same, "shapes": {}}
    ta, tb = np.array(times["A"]), np.array(times["B"])
    res["all"] = {"a_ms": float(np.median(ta)), "b_ms": float(np.median(tb)), "ratio": float(np.median(tb) / np.median(ta))}
    for s in sorted(set(shapes)):
        m = shapes == s
        res["shapes"][s] = {"n": int(m.sum()), "a_ms": float(np.median(ta[m])), "b_ms": float(np.median(tb[m])),
                            "ratio": float(np.median(tb[m]) / np.median(ta[m]))}
    return res


def run_pipeline(args: argparse.Namespace) -> dict:
    """--pipeline: both versions inside GraspPipeline, frame by frame (see the module docstring)."""
    from edgegrasp.runtime import Detector, GraspPipeline

    root = Path(args.ref)
    k_a, s_a = load_reference(root / "grasp" if (root / "grasp").is_dir() else root)
    versions = {"A": (k_a, s_a), "B": (kernels_b, shapes_b)}
    scenes = [B._render(s, args.imgsz, args.cache) for start in B._seed_starts(args.seed) for s in range(start, start + args.scenes)]
    pipe = GraspPipeline(Detector(args.pipeline, threads=2), camera=CameraIntrinsics.from_dict(scenes[0].camera.to_dict()))
    pipe.warmup()
    for v in versions.values():
        use(*v)
        ex.warm_up(pipe.grasp_params)
    each = {v: [] for v in versions}
    frame = {v: [] for v in versions}
    same = frames = 0
    for rep in range(2):
        for i, sc in enumerate(scenes):
            got = {}
            for v in (("A", "B") if (i + rep) % 2 == 0 else ("B", "A")):
                use(*versions[v])
                r = pipe.run(sc.image, sc.depth_mm, color_order="rgb")
                each[v] += r.grasp_ms_each
                frame[v].append(r.timings["total_ms"])
                got[v] = repr(r.grasps)
            same += got["A"] == got["B"]
            frames += 1
    use(*versions["B"])
    out = {"frames": frames, "identical": same}
    for v in versions:
        out[v] = {"detections": len(each[v]), "det_ms_median": float(np.median(each[v])) if each[v] else float("nan"),
                  "frame_ms_mean": float(np.mean(frame[v]))}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ref", required=True, help="the other checkout (A), or its grasp/ folder")
    ap.add_argument("--seed", default="5000", help="first scene seed(s), comma-separated (as bench_grasp.py)")
    ap.add_argument("--scenes", type=int, default=100, help="scenes per seed")
    ap.add_argument("--imgsz", type=int, default=416)
    ap.add_argument("--repeat", type=int, default=3, help="runs per detection and version; the fastest counts")
    ap.add_argument("--cache", default=None, help="cache rendered scenes in this folder (bench_grasp.py's)")
    ap.add_argument("--pipeline", default=None, metavar="MODEL",
                    help="time both inside GraspPipeline with this exported model (the detector's boxes) instead")
    args = ap.parse_args(argv)
    if args.pipeline:
        r = run_pipeline(args)
        print(f"{r['frames']} frames through the pipeline with each: grasps "
              + ("identical" if r["identical"] == r["frames"] else f"DIFFER in {r['frames'] - r['identical']} frames"))
        for v in ("A", "B"):
            print(f"{v}: {r[v]['detections']} detections, median {r[v]['det_ms_median']:.3f} ms; "
                  f"frame mean {r[v]['frame_ms_mean']:.2f} ms ({1e3 / r[v]['frame_ms_mean']:.1f} frames/s)")
        print(f"B / A: median detection {r['B']['det_ms_median'] / r['A']['det_ms_median']:.3f}, "
              f"frame {r['B']['frame_ms_mean'] / r['A']['frame_ms_mean']:.3f}")
        return 0
    r = run(args)
    print(f"{r['dishes']} dishes, {r['runs']} runs of each: grasps "
          + ("identical" if r["identical"] == r["runs"] else f"DIFFER in {r['runs'] - r['identical']} runs"))
    print(f"{'shape':<10} {'n':>5} {'A ms':>7} {'B ms':>7} {'B / A':>6}")
    for name, row in [("all", {**r["all"], "n": r["dishes"]})] + list(r["shapes"].items()):
        print(f"{name:<10} {row['n']:>5} {row['a_ms']:>7.3f} {row['b_ms']:>7.3f} {row['ratio']:>6.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
