"""Training runs end to end, resumes exactly, and keeps DDP replicas identical."""

import csv
import os
import socket
import subprocess
import sys
import textwrap

import pytest
import torch

from edgegrasp.model_zoo.augment import AugmentConfig
from edgegrasp.model_zoo.checkpoint import CheckpointError, load_checkpoint
from edgegrasp.model_zoo.train import TrainConfig, train


def _cfg(data, out, **kw):
    base = dict(data=str(data), epochs=2, batch=4, imgsz=64, workers=0, out=str(out), threads=1, close_mosaic=1,
                warmup_epochs=0.5, augment=AugmentConfig(degrees=5.0))
    base.update(kw)
    return TrainConfig(**base)


def test_train_writes_checkpoints_that_load_weights_only(tiny_data, tmp_path):
    summary = train(_cfg(tiny_data, tmp_path / "run", l1_epochs=1), verbose=False)
    ck = load_checkpoint(summary["best"])
    assert ck.names == ["box", "disc"] and ck.shapes == ["square", "circle"] and ck.imgsz == (64, 64)
    model = ck.build()
    with torch.no_grad():
        assert model(torch.rand(1, 3, 64, 64)).shape == (1, 84, 7)
    assert (tmp_path / "run" / "results.csv").read_text().count("\n") == 3  # header + 2 epochs
    assert "map50" in (tmp_path / "run" / "results.csv").read_text().splitlines()[0]
    rows = list(csv.DictReader(open(tmp_path / "run" / "results.csv")))
    assert float(rows[0]["l1"]) == 0.0 and float(rows[1]["l1"]) > 0.0  # the L1 term only in the final epoch
    assert torch.load(summary["last"], weights_only=True)["epoch"] == 1


def test_resume_continues_exactly(tiny_data, tmp_path):
    full = train(_cfg(tiny_data, tmp_path / "full"), verbose=False)
    # the same run killed after its first epoch (2 steps of 4 images), then resumed
    train(_cfg(tiny_data, tmp_path / "cut", max_steps=2), verbose=False)
    assert load_checkpoint(tmp_path / "cut" / "last.pt").extra["epoch"] == 0
    train(None, resume=str(tmp_path / "cut" / "last.pt"), verbose=False)
    a = load_checkpoint(full["last"]).state_dict
    b = load_checkpoint(tmp_path / "cut" / "last.pt").state_dict
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_corrupt_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="bad.pt"):
        load_checkpoint(bad)
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(CheckpointError, match="not an edgegrasp checkpoint"):
        load_checkpoint(foreign)


def test_ddp_two_cpu_processes_keep_replicas_identical(tiny_data, tmp_path):
    script = tmp_path / "ddp.py"
    script.write_text(textwrap.dedent(f"""
        import hashlib, os, sys, torch, torch.distributed as dist
        from edgegrasp.model_zoo.augment import AugmentConfig
        from edgegrasp.model_zoo import train as T
        captured = {{}}
        orig = T.ModelEMA.update
        def spy(self, model):
            orig(self, model)
            captured['model'] = model
        T.ModelEMA.update = spy
        dist.init_process_group("gloo")  # the script's own group: train() uses it and leaves it alive
        cfg = T.TrainConfig(data={str(tiny_data)!r}, epochs=1, batch=4, imgsz=64, workers=0, out={str(tmp_path / 'ddp')!r},
                            threads=1, max_steps=2, augment=AugmentConfig(degrees=0.0))
        T.train(cfg, verbose=False)
        assert dist.is_initialized()
        # parameters, not BatchNorm running stats: DDP re-broadcasts rank 0's buffers at every forward,
        # so each rank's last local update of them is discarded anyway
        params = dict(captured['model'].named_parameters())
        h = hashlib.sha256(b''.join(params[k].detach().numpy().tobytes() for k in sorted(params))).hexdigest()
        hashes = [None] * dist.get_world_size()
        dist.all_gather_object(hashes, h)
        if dist.get_rank() == 0:
            print('HASHES', hashes)
        dist.barrier()
        dist.destroy_process_group()
        sys.stdout.flush()
        os._exit(0)  # no interpreter teardown beside gloo's exiting threads (a rare SIGABRT there)
    """))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with socket.socket() as s:  # a free loopback port for the rendezvous
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_addr=127.0.0.1",
         f"--master_port={port}", str(script)],
        capture_output=True, text=True, timeout=300, env=env,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    line = next(l for l in r.stdout.splitlines() if l.startswith("HASHES"))
    hashes = eval(line[len("HASHES "):])
    assert len(hashes) == 2 and hashes[0] == hashes[1]


def test_train_destroys_only_the_process_group_it_made(monkeypatch):
    """Under torchrun train() makes the gloo group when nobody has and destroys it when it ends, error or
    not (one left to interpreter shutdown can abort the process); a group the caller made stays."""
    import torch.distributed as dist

    from edgegrasp.model_zoo import train as T

    calls, alive = [], [False]
    monkeypatch.setattr(T, "_dist_info", lambda: (0, 2))
    monkeypatch.setattr(dist, "is_initialized", lambda: alive[0])
    monkeypatch.setattr(dist, "init_process_group", lambda backend: (calls.append("init"), alive.__setitem__(0, True)))
    monkeypatch.setattr(dist, "destroy_process_group", lambda: (calls.append("destroy"), alive.__setitem__(0, False)))

    def failing(*a):
        raise RuntimeError("a step failed")

    monkeypatch.setattr(T, "_train", failing)
    with pytest.raises(RuntimeError, match="a step failed"):
        T.train(None)
    assert calls == ["init", "destroy"] and not alive[0]
    monkeypatch.setattr(T, "_train", lambda *a: {"ok": True})
    alive[0] = True  # the caller's own group
    calls.clear()
    assert T.train(None) == {"ok": True}
    assert calls == [] and alive[0]

@pytest.mark.parametrize("scale, closing", [
    ((0.5, 1.5), (0.8, 1.2)),   # the default range narrows to 0.8-1.2
    ((0.9, 1.1), (0.9, 1.1)),   # an already narrow range is kept
    ((1.0, 1.0), (1.0, 1.0)),
    ((1.3, 1.6), (1.0, 1.0)),   # no overlap with 0.8-1.2: true size
])
def test_closing_augment_stays_inside_the_run_range(scale, closing):
    from edgegrasp.model_zoo.train import closing_augment

    aug = closing_augment(AugmentConfig(scale=scale, degrees=10.0, mosaic=1.0, hsv_v=0.3))
    assert aug.scale == closing
    assert aug.mosaic == 0.0 and aug.degrees == 0.0 and aug.translate == 0.05
    assert aug.hsv_v == 0.3  # photometric jitter is untouched


def test_cli_scale_reaches_the_saved_config(tiny_data, tmp_path):
    from typer.testing import CliRunner

    from edgegrasp.cli.app import app

    out = tmp_path / "run"
    common = [str(tiny_data), "--epochs", "1", "--batch", "4", "--imgsz", "64", "--workers", "0", "--threads", "1",
              "--max-steps", "1", "--out", str(out)]
    r = CliRunner().invoke(app, ["train", *common, "--scale", "0.9,1.1", "--l1-epochs", "3", "--l1-weight", "0.5",
                                 "--class-box-weight", "disc=3", "--class-box-weight", "box=0.5"])
    assert r.exit_code == 0, r.output
    saved = TrainConfig.from_dict(load_checkpoint(out / "last.pt").extra["train_args"])
    assert saved.augment.scale == (0.9, 1.1)
    assert (saved.l1_epochs, saved.l1_weight) == (3, 0.5)
    assert saved.class_box_weights == {"disc": 3.0, "box": 0.5}
    for bad, why in (("disc", "NAME=FACTOR"), ("disc=x", "NAME=FACTOR"), ("disc=-1", "FACTOR >= 0"), ("=2", "NAME=FACTOR"),
                     ("plate=2", "plate, not classes of this dataset")):
        r = CliRunner().invoke(app, ["train", *common, "--class-box-weight", bad])
        assert r.exit_code == 2 and why in r.output, (bad, r.output)
    for bad, why in (("1.1", "LO,HI"), ("a,b", "LO,HI"), ("1.2,0.8", "LO <= HI"), ("0,1", "0 < LO")):
        r = CliRunner().invoke(app, ["train", *common, "--scale", bad])
        assert r.exit_code == 2 and why in r.output, (bad, r.output)


def test_results_csv_keeps_the_header_a_resumed_run_began_with(tmp_path):
    from edgegrasp.model_zoo.train import _append_csv

    path = tmp_path / "results.csv"
    path.write_text("epoch,loss,map50\n1,2.0,0.5\n")  # written before the l1 column existed
    _append_csv(path, {"epoch": 2, "loss": 1.5, "l1": 0.3, "map50": 0.6})
    rows = list(csv.DictReader(open(path)))
    assert rows[1] == {"epoch": "2", "loss": "1.5", "map50": "0.6"}
