"""Tiny end-to-end runs through the CLI: synth → train → evaluate → predict → export, and
bad input answered with one sentence (exit status 2, no traceback)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from depthstream.cli import main


def run_cli(*args, expect=0):
    """Run ``depthstream`` in a subprocess (as a user would) and return (stdout, stderr)."""
    proc = subprocess.run([sys.executable, "-m", "depthstream.cli", *map(str, args)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == expect, proc.stderr[-3000:]
    return proc.stdout, proc.stderr


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A synthetic KITTI tree and a model trained on it for a few steps (shared by the tests)."""
    root = tmp_path_factory.mktemp("e2e")
    data = root / "kitti"
    out, _ = run_cli("synth", "--scene", "driving", "--out", data, "--sequences", 3, "--frames", 5, "--height", 64, "--width", 192, "--seed", 1)
    assert str(data) in out
    run = root / "run"
    out, _ = run_cli(
        "train", "--config", "configs/quickstart.yaml", f"data.root={data}", f"train.out_dir={run}",
        "data.height=64", "data.width=192", "train.epochs=2", "train.batch_size=2", "train.progress=false",
    )
    assert str(run) in out
    return data, run


def test_train_writes_a_run_directory(trained):
    data, run = trained
    for name in ("config.yaml", "last.pt", "best.pt", "metrics.json"):
        assert (run / name).is_file(), name
    history = json.loads((run / "metrics.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2]
    assert all(np.isfinite(h["train_loss"]) for h in history)
    assert "val_abs_rel" in history[-1]
    assert any((run / "tb").iterdir())


def test_evaluate_prints_and_writes_the_eigen_metrics(trained, tmp_path):
    data, run = trained
    out, _ = run_cli("evaluate", run / "best.pt", "--data", data, "--out", tmp_path)
    assert "abs_rel" in out and "rmse_log" in out
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    mean = metrics["all"]
    assert 0 <= mean["abs_rel"] and 0 <= mean["a1"] <= 1
    assert (tmp_path / "metrics.md").read_text().startswith("| sequence | abs_rel")


def test_evaluate_refuses_a_test_split_that_holds_training_frames(trained, tmp_path):
    data, run = trained
    splits = tmp_path / "splits"
    splits.mkdir()
    train = (data / "splits" / "train_files.txt").read_text()
    (splits / "train_files.txt").write_text(train)
    (splits / "test_files.txt").write_text(train.splitlines()[0] + "\n")  # a training frame
    _, err = run_cli("evaluate", run / "best.pt", "--data", data, "--split-dir", splits, "--out", tmp_path / "e", expect=2)
    assert "test split shares 1 of its 1 frames with the train split" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "e" / "metrics.json").exists()


def test_predict_writes_what_it_says(trained, tmp_path):
    data, run = trained
    frame = next((data / "2011_09_26").glob("*_sync/image_02/data/0000000001.png"))
    out, _ = run_cli("predict", run / "best.pt", frame, "--out", tmp_path / "one", "--raw", "png16")
    colour = tmp_path / "one" / "0000000001_depth.png"
    raw = tmp_path / "one" / "0000000001_depth16.png"
    assert colour.is_file() and raw.is_file()
    assert Image.open(colour).size == Image.open(frame).size
    depth16 = np.asarray(Image.open(raw))
    assert depth16.dtype == np.uint16 and depth16.max() > 0
    # folder → one PNG + one .npy per image, in metres within the model's range
    folder = frame.parent
    run_cli("predict", run / "best.pt", folder, "--out", tmp_path / "folder")
    npys = sorted((tmp_path / "folder").glob("*.npy"))
    assert len(npys) == len(list(folder.glob("*.png")))
    depth = np.load(npys[0])
    assert depth.shape == (64, 192) and 0.1 <= depth.min() and depth.max() <= 100.0


def test_predict_video(trained, tmp_path):
    import imageio.v3 as iio

    data, run = trained
    frames = [np.asarray(Image.open(p)) for p in sorted((data / "2011_09_26").glob("*0001_sync/image_02/data/*.png"))]
    video = tmp_path / "clip.mp4"
    iio.imwrite(video, np.stack(frames), fps=5, codec="libx264", plugin="FFMPEG")
    out, _ = run_cli("predict", run / "best.pt", video, "--out", tmp_path / "v")
    written = tmp_path / "v" / "clip_depth.mp4"
    assert written.is_file()
    assert len(list((tmp_path / "v").glob("*.npy"))) == len(frames)


def test_resume_continues_a_finished_run_without_change(trained, tmp_path):
    import torch

    data, run = trained
    before = torch.load(run / "last.pt", weights_only=True)["model"]
    run_cli("train", "--config", "configs/quickstart.yaml", f"data.root={data}", f"train.out_dir={run}",
            "data.height=64", "data.width=192", "train.epochs=2", "train.batch_size=2", "train.progress=false", "--resume")
    after = torch.load(run / "last.pt", weights_only=True)["model"]
    assert all(torch.equal(before[k], after[k]) for k in before)


@pytest.mark.parametrize(
    "argv, words",
    [
        (["train", "--config", "missing.yaml"], "config file 'missing.yaml' does not exist"),
        (["train", "optim.lrr=1"], "unknown config key 'optim.lrr'"),
        (["train", "data.root=/nonexistent/kitti"], "/nonexistent/kitti"),
        (["predict", "nope.pt", "x.png"], "nope.pt"),
        (["evaluate", "nope.pt", "--data", "."], "nope.pt"),
        (["synth", "--out", "/tmp/x", "--frames", "0"], "--frames"),
    ],
)
def test_bad_input_is_one_sentence(argv, words, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert words in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


def test_reconstruct_with_ground_truth_depth_and_poses(tmp_path):
    import trimesh

    from depthstream.evaluation import read_tum

    data = tmp_path / "scared"
    run_cli("synth", "--scene", "endoscopy", "--out", data, "--sequences", 1, "--frames", 4, "--height", 64, "--width", 96)
    out, _ = run_cli("reconstruct", "--data", data, "--format", "scared", "--gt-depth", "--gt-pose", "--out", tmp_path / "recon")
    assert "mesh.ply" in out
    mesh = trimesh.load(tmp_path / "recon" / "mesh.ply")
    assert len(mesh.faces) > 100
    timestamps, poses = read_tum(tmp_path / "recon" / "trajectory.txt")
    assert len(timestamps) == 4 and np.allclose(poses[0], np.eye(4), atol=1e-6)
    # the fused surface lies on the ground-truth points (back-projected GT depth), within 2 voxels
    from scipy.spatial import cKDTree

    voxel = float(out.split("voxel ")[1].split(")")[0])
    points = trimesh.load(tmp_path / "recon" / "points.ply").vertices
    distances, _ = cKDTree(points).query(mesh.vertices)
    # (far walls are sampled sparsely at 64x96, so the tail measures pixel spacing, not the fusion)
    assert np.median(distances) < voxel and np.percentile(distances, 75) < 2 * voxel


def test_reconstruct_needs_a_model_or_ground_truth(capsys):
    assert main(["reconstruct", "--data", ".", "--gt-depth"]) == 2
    assert "checkpoint is needed" in capsys.readouterr().err


# ----------------------------------------------------------------------------- a user's own footage, no ground truth
# (issue 11: self-supervised configs on a folder of frames, an MP4 and a GT-less SCARED tree)

TINY = ["data.height=64", "data.width=128", "train.batch_size=2", "train.max_steps_per_epoch=1",
        "train.progress=false", "data.num_workers=0", "eval.batch_size=4"]
INTRINSICS = "{intrinsics: [120.0, 120.0, 96.0, 48.0]}"  # fx, fy, cx, cy of the 96x192 frames


def _frames_folder(synth_kitti, dst):
    import shutil

    src = next(synth_kitti.glob("*/*_sync/image_02/data"))
    shutil.copytree(src, dst)
    return dst


def _records(run):
    return json.loads((run / "metrics.json").read_text())


def test_monocular_config_trains_resumes_evaluates_and_predicts_on_a_folder_of_frames(synth_kitti, tmp_path):
    folder = _frames_folder(synth_kitti, tmp_path / "frames")
    run = tmp_path / "run"
    train = ["train", "--config", "configs/monodepth2_driving.yaml", "data.format=video", f"data.root={folder}",
             f"data.layout_args={INTRINSICS}", f"train.out_dir={run}", *TINY]
    run_cli(*train, "train.epochs=1")
    run_cli(*train, "train.epochs=2", "--resume")
    records = _records(run)
    assert [r["epoch"] for r in records] == [1, 2]
    assert all(r["score"] == "val_photometric" and np.isfinite(r["val_photometric"]) for r in records)
    assert all(0 < r["val_photometric"] < 1 and -1 <= r["val_ncc"] <= 1 for r in records)
    assert "val_abs_rel" not in records[-1]
    best = [r for r in records if r["best"]][-1]  # best.pt is the lowest photometric error so far
    assert best["val_photometric"] == min(r["val_photometric"] for r in records)
    out, _ = run_cli("evaluate", run / "best.pt", "--data", folder, "--format", "video", "--ncc", "--out", tmp_path / "ev")
    assert "depth metrics skipped" in out
    scores = json.loads((tmp_path / "ev" / "self_supervised.json").read_text())
    ncc = scores["ncc"]
    assert list(ncc) == ["frames"] and -1 <= ncc["frames"] <= 1  # the folder is the sequence
    # a video has no held-out frames: said, and recorded beside the scores
    assert "without held-out frames" in out and scores["held_out"] is False
    run_cli("predict", run / "best.pt", folder, "--out", tmp_path / "pred")
    assert len(list((tmp_path / "pred").glob("*.npy"))) == len(list(folder.glob("*.png")))


def test_monocular_config_trains_on_an_mp4(synth_kitti, tmp_path):
    import imageio.v3 as iio

    frames = sorted(_frames_folder(synth_kitti, tmp_path / "frames").glob("*.png"))
    video = tmp_path / "drive.mp4"
    iio.imwrite(video, np.stack([np.asarray(Image.open(p)) for p in frames]), fps=5, codec="libx264", plugin="FFMPEG")
    run = tmp_path / "run"
    run_cli("train", "--config", "configs/monodepth2_driving.yaml", "data.format=video", f"data.root={video}",
            f"data.layout_args={INTRINSICS}", f"train.out_dir={run}", "train.epochs=1", *TINY)
    assert [r["score"] for r in _records(run)] == ["val_photometric"]
    out, _ = run_cli("evaluate", run / "best.pt", "--data", video, "--format", "video", "--ncc", "--out", tmp_path / "ev")
    assert "per sequence: drive:" in out  # intrinsics taken from the run's data.layout_args


def test_endoscopic_config_trains_resumes_evaluates_and_predicts_on_scared_without_ground_truth(synth_scared_no_gt, tmp_path):
    run = tmp_path / "run"
    train = ["train", "--config", "configs/endo_full.yaml", f"data.root={synth_scared_no_gt}", f"train.out_dir={run}",
             *TINY, "data.width=64"]
    run_cli(*train, "train.epochs=1")
    run_cli(*train, "train.epochs=2", "--resume")
    records = _records(run)
    assert [r["epoch"] for r in records] == [1, 2]
    assert all(r["score"] == "val_photometric" and -1 <= r["val_ncc"] <= 1 for r in records)
    out, _ = run_cli("evaluate", run / "best.pt", "--data", synth_scared_no_gt, "--format", "scared", "--ncc", "--pose",
                     "--out", tmp_path / "ev")
    extra = json.loads((tmp_path / "ev" / "self_supervised.json").read_text())
    assert {"ncc", "pose"} <= set(extra) and extra["held_out"] is True
    assert all(np.isfinite(v["snippet_ate_mean"]) and np.isfinite(v["trajectory_ate"]) for v in extra["pose"].values())
    frame = next(synth_scared_no_gt.glob("dataset*/keyframe1/image_02/data/0000000002.png"))
    run_cli("predict", run / "best.pt", frame, "--out", tmp_path / "pred")
    assert (tmp_path / "pred" / "0000000002_depth.npy").is_file()


# ----------------------------------------------------------------------------- bad input, before any work (issue 11)


def _one_sentence(capsys, argv, words):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


def test_supervised_training_without_ground_truth_is_refused_before_the_first_epoch(synth_kitti, synth_kitti_no_gt, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    _one_sentence(capsys, ["train", "--config", "configs/quickstart.yaml", f"data.root={synth_kitti_no_gt}",
                           f"train.out_dir={run}", *TINY], ["objective 'supervised'", "training split", "has none"])
    # ground truth for training but not for validation (the val drive's proj_depth removed)
    root = tmp_path / "kitti"
    shutil.copytree(synth_kitti, root)
    val_drive = (root / "splits" / "val_files.txt").read_text().split()[0].split("/")[-1]
    shutil.rmtree(next(root.glob(f"*/{val_drive}/proj_depth")))
    _one_sentence(capsys, ["train", "--config", "configs/quickstart.yaml", f"data.root={root}", f"train.out_dir={run}",
                           *TINY], ["validation split", "has none", "train.val_score=loss"])
    assert not (run / "last.pt").exists()


def test_video_without_intrinsics_names_the_key(synth_kitti, tmp_path, capsys):
    folder = _frames_folder(synth_kitti, tmp_path / "frames")
    _one_sentence(capsys, ["train", "--config", "configs/monodepth2_driving.yaml", "data.format=video",
                           f"data.root={folder}", f"train.out_dir={tmp_path / 'run'}", *TINY],
                  ["data.layout_args={intrinsics: [fx, fy, cx, cy]}", "3x3", str(folder)])


def test_input_too_small_for_the_output_stride_names_the_accepted_sizes(synth_kitti, tmp_path, capsys):
    run = tmp_path / "run"
    _one_sentence(capsys, ["train", "--config", "configs/stereo/t1_godard_os64.yaml", f"data.root={synth_kitti}",
                           "data.depth_source=proj_depth", f"train.out_dir={run}", *TINY],
                  ["64x128", "output stride 64", "multiples of 32 and at least 96"])
    assert not (run / "last.pt").exists()


def test_a_checkpoint_with_pickled_code_is_refused_by_name(tmp_path, capsys):
    import argparse

    import torch

    evil = tmp_path / "evil.pt"
    torch.save({"model": {}, "payload": argparse.Namespace(x=1)}, evil)
    err = _one_sentence(capsys, ["predict", str(evil), "x.png"],
                        ["contains the executable object 'argparse.Namespace'", "will not be loaded", str(evil)])
    assert "weights_only" not in err
