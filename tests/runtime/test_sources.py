import warnings

import cv2
import numpy as np
import pytest

from edgegrasp.runtime.sources import (
    DepthMissingError,
    ImageReadError,
    SourceError,
    decode_image,
    open_source,
    read_image,
)


@pytest.fixture
def scene_dirs(tmp_path):
    img_dir, depth_dir = tmp_path / "images", tmp_path / "depth"
    img_dir.mkdir()
    depth_dir.mkdir()
    for i in (1, 2, 10):
        cv2.imwrite(str(img_dir / f"f{i}.png"), np.full((24, 32, 3), i, np.uint8))
        if i != 2:
            cv2.imwrite(str(depth_dir / f"f{i}.png"), np.full((24, 32), 600 + i, np.uint16))
    (img_dir / "notes.txt").write_text("not an image")
    return img_dir, depth_dir


def test_folder_in_natural_order_with_depth(scene_dirs):
    img_dir, depth_dir = scene_dirs
    src = open_source(img_dir, depth_dir, missing_depth="warn")
    assert len(src) == 3
    with pytest.warns(UserWarning, match="no depth frame for f2.png"):
        frames = list(src)
    assert [f.name for f in frames] == ["f1.png", "f2.png", "f10.png"]
    assert frames[0].depth.dtype == np.uint16 and int(frames[0].depth[0, 0]) == 601
    assert frames[1].depth is None and int(frames[2].depth[0, 0]) == 610
    with pytest.raises(DepthMissingError, match="f2.png"):
        list(open_source(img_dir, depth_dir))


def test_single_image_with_depth_file(scene_dirs):
    img_dir, depth_dir = scene_dirs
    (frame,) = list(open_source(img_dir / "f1.png", depth_dir / "f10.png"))
    assert frame.image.shape == (24, 32, 3) and int(frame.depth[0, 0]) == 610
    with pytest.raises(SourceError, match="one file"):
        open_source(img_dir, depth_dir / "f1.png")


def test_bad_depth_is_named(scene_dirs, tmp_path):
    img_dir, _ = scene_dirs
    d = tmp_path / "d8"
    d.mkdir()
    cv2.imwrite(str(d / "f1.png"), np.zeros((24, 32), np.uint8))
    with pytest.raises(ImageReadError, match="f1.png.*8-bit"):
        list(open_source(img_dir / "f1.png", d / "f1.png"))
    cv2.imwrite(str(d / "f1.png"), np.zeros((12, 32), np.uint16))
    with pytest.raises(ImageReadError, match="f1.png.*32x12"):
        list(open_source(img_dir / "f1.png", d / "f1.png"))


def test_corrupt_images_are_named(scene_dirs):
    img_dir, _ = scene_dirs
    good = (img_dir / "f1.png").read_bytes()
    (img_dir / "f5.png").write_bytes(good[: len(good) // 3])
    (img_dir / "f6.jpg").write_bytes(b"\xff\xd8 garbage")
    with pytest.raises(ImageReadError, match="f5.png"):
        list(open_source(img_dir))
    src = open_source(img_dir, skip_unreadable=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        names = [f.name for f in src]
    assert names == ["f1.png", "f2.png", "f10.png"]
    assert {p.name for p, _ in src.skipped} == {"f5.png", "f6.jpg"}
    with pytest.raises(ImageReadError):
        decode_image(b"")
    with pytest.raises(FileNotFoundError):
        read_image(img_dir / "missing.png")


def test_missing_and_empty_sources(tmp_path):
    with pytest.raises(SourceError, match="not found"):
        open_source(tmp_path / "nothing_here")
    with pytest.raises(SourceError, match="no images"):
        open_source(tmp_path)
    with pytest.raises(SourceError, match="camera 97"):
        open_source(97)


def test_video_file(tmp_path):
    path = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    if not vw.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG AVI")
    for i in range(5):
        vw.write(np.full((24, 32, 3), i * 40, np.uint8))
    vw.release()
    with open_source(path, max_frames=3) as src:
        frames = list(src)
    assert [f.name for f in frames] == ["clip_000000", "clip_000001", "clip_000002"]
    assert frames[0].image.shape == (24, 32, 3)
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video")
    with pytest.raises(SourceError, match="bad.mp4"):
        open_source(bad)
