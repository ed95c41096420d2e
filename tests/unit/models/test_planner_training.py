"""Planner training pipeline: expert data in ViNT's layout, the dataset's labels, a few steps."""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from PIL import Image

from models.planner import train as train_mod
from models.planner.checkpoint import load_checkpoint, read_meta
from models.planner.dataset import ViNTDataset, action_label, decode_frames
from sitl import datagen


def _synthetic_traj(folder: Path, positions: np.ndarray, yaws: np.ndarray) -> None:
    folder.mkdir(parents=True)
    rng = np.random.default_rng(len(positions))
    for i in range(len(positions)):
        img = rng.integers(0, 255, (64, 85, 3), dtype=np.uint8)
        Image.fromarray(img).save(folder / f"{i}.jpg")
    with open(folder / "traj_data.pkl", "wb") as f:
        pickle.dump({"position": positions, "yaw": yaws}, f)


@pytest.fixture(scope="module")
def expert_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("expert")
    records = datagen.generate(
        out,
        ["box", "furniture"],
        episodes=1,
        rate_hz=4.0,
        camera=datagen.CameraConfig(width=85, height=64),
        max_episode_s=30.0,
    )
    assert [r.reached_goal for r in records] == [True, True]
    return out


@pytest.mark.render
def test_datagen_writes_vint_layout(expert_data: Path) -> None:
    folders = sorted(p for p in expert_data.iterdir() if p.is_dir())
    assert [p.name for p in folders] == ["box_0", "furniture_0"]
    for folder in folders:
        with open(folder / "traj_data.pkl", "rb") as f:
            data = pickle.load(f)
        assert set(data) == {"position", "yaw"}
        T = len(data["yaw"])
        assert data["position"].shape == (T, 2) and data["yaw"].shape == (T,)
        assert T >= 6
        assert sorted(p.name for p in folder.glob("*.jpg")) == sorted(f"{i}.jpg" for i in range(T))
        assert np.asarray(Image.open(folder / "0.jpg")).shape == (64, 85, 3)
        # 1 m/s at 4 Hz: consecutive frames ~0.25 m apart (the metric waypoint spacing).
        steps = np.linalg.norm(np.diff(data["position"], axis=0), axis=1)
        assert 0.15 < float(np.median(steps)) < 0.3
        # The expert faces where it flies, so its own motion is "forward" in ViNT's frame.
        labels = action_label(data["position"], data["yaw"], T // 2, 1, 0.25)
        assert labels[0, 0] > 0.5 and abs(labels[0, 1]) < 0.5


@pytest.mark.render
def test_datagen_unicycle_expert_never_moves_sideways(tmp_path: Path) -> None:
    """`--expert unicycle`: every recorded step lies along the heading it was taken at, where
    the holonomic expert slides sideways (furniture 99: the path leaves the start 99 degrees
    off the start heading); dataset.json names the expert."""
    import json

    def max_sideways(expert: str) -> float:
        out = tmp_path / expert
        args = ["--out", str(out), "--scenario", "furniture", "--episodes", "1", "--seed", "99"]
        assert datagen.main([*args, "--width", "85", "--height", "64", "--expert", expert]) == 0
        assert json.loads((out / "dataset.json").read_text())["expert"] == expert
        with open(out / "furniture_99" / "traj_data.pkl", "rb") as f:
            data = pickle.load(f)
        T = len(data["yaw"])
        pos, yaw = data["position"], data["yaw"]
        return max(abs(action_label(pos, yaw, t, 1, 0.25)[0, 1]) for t in range(T - 1))

    # 1 m/s at 4 Hz is 1 unit per frame; a yaw turn within one frame bends it a little.
    assert max_sideways("unicycle") < 0.35 < max_sideways("holonomic")
    with pytest.raises(SystemExit):  # argparse refuses an unknown expert
        datagen.main(
            ["--out", str(tmp_path), "--scenario", "box", "--episodes", "1", "--expert", "teleport"]
        )


@pytest.mark.render
def test_multi_goal_datagen_flies_each_goal_of_the_room_past_the_other_panels(
    tmp_path: Path,
) -> None:
    """`--goals 3`: one seed is one room with three panels, flown once to each goal from the
    same start; every flight ends at its own goal, clear of the other two panels (obstacles),
    which are in view at the start (distractors), and dataset.json names each target."""
    import json

    from sitl.world import generate_layout

    argv = ["--out", str(tmp_path), "--scenario", "box", "--episodes", "1", "--seed", "6000"]
    assert datagen.main([*argv, "--width", "85", "--height", "64", "--goals", "3"]) == 0
    room = generate_layout("box", 6000, 3)
    meta = json.loads((tmp_path / "dataset.json").read_text())
    assert meta["goals"] == 3 and not meta["skipped"]
    names = [t["name"] for t in meta["trajectories"]]
    assert names == ["box_6000_g0", "box_6000_g1", "box_6000_g2"]
    assert [t["goal_item"] for t in meta["trajectories"]] == [g.item for g in room.goals]
    starts = []
    for name, goal in zip(names, room.goals, strict=True):
        with open(tmp_path / name / "traj_data.pkl", "rb") as f:
            data = pickle.load(f)
        north_east = np.stack([data["position"][:, 0], -data["position"][:, 1]], axis=1)
        starts.append(north_east[0])
        assert math.dist(north_east[-1], (goal.north_m, goal.east_m)) <= 0.6
        for other in room.goals:
            if other.item != goal.item:  # never through another goal's panel
                assert not other.panel.contains(*north_east.T, 0.1).any()
    assert np.allclose(starts, starts[0], atol=1e-6)
    # The three trajectories differ (different goals), though they start from one frame.
    first = [np.asarray(Image.open(tmp_path / n / "0.jpg"), dtype=float) for n in names]
    assert np.abs(first[0] - first[1]).mean() < 1.0
    finals = [tmp_path / n / f"{len(list((tmp_path / n).glob('*.jpg'))) - 1}.jpg" for n in names]
    assert len({f.read_bytes() for f in finals}) == 3
    with pytest.raises(SystemExit):
        datagen.main([*argv, "--goals", "x"])
    assert datagen.main([*argv, "--goals", "0"]) == 2


def test_datagen_refuses_held_out(tmp_path: Path) -> None:
    assert datagen.main(["--out", str(tmp_path), "--scenario", "barrier", "--episodes", "1"]) == 2
    assert not list(tmp_path.glob("barrier_*"))


def test_ned_to_vint_frame() -> None:
    # Facing east (yaw_ned +90 deg) and moving east one metre is one metre forward.
    p0, y0 = datagen.ned_to_vint(np.array([0.0, 0.0, -1.2]), math.pi / 2)
    p1, _ = datagen.ned_to_vint(np.array([0.0, 1.0, -1.2]), math.pi / 2)
    lab = action_label(np.stack([p0, p1]), np.array([y0, y0]), 0, 1, 1.0)
    np.testing.assert_allclose(lab[0], [1.0, 0.0, 1.0, 0.0], atol=1e-12)
    # Facing north, a point to the east (right) has y < 0 (y is left).
    q0, z0 = datagen.ned_to_vint(np.zeros(3), 0.0)
    q1, _ = datagen.ned_to_vint(np.array([0.0, 2.0, 0.0]), 0.0)
    lab = action_label(np.stack([q0, q1]), np.array([z0, z0]), 0, 1, 1.0)
    np.testing.assert_allclose(lab[0, :2], [0.0, -2.0], atol=1e-12)


def test_dataset_labels_on_known_trajectory(tmp_path: Path) -> None:
    T = 12
    north = 0.25 * np.arange(T)
    # Straight north at yaw 0 in the ViNT frame ([north, -east]), then a second trajectory.
    _synthetic_traj(tmp_path / "a", np.stack([north, np.zeros(T)], 1), np.zeros(T))
    turn = np.linspace(0.0, 0.5, T)
    _synthetic_traj(tmp_path / "b", np.stack([np.zeros(T), north], 1), turn)
    ds = ViNTDataset(tmp_path, p_negative=0.0, max_dist=20, waypoint_spacing_m=0.25)
    assert len(ds) == 2 * (T - 5)
    item = ds[0]  # trajectory a, t = 5
    assert item["obs_img"].shape == (18, 64, 85) and item["goal_img"].shape == (3, 64, 85)
    assert item["action_label"].shape == (5, 4) and item["action_mask"].item() == 1.0
    expected = np.array([[k, 0.0, 1.0, 0.0] for k in range(1, 6)])
    np.testing.assert_allclose(item["action_label"].numpy(), expected, atol=1e-6)
    assert 0 <= item["dist_label"].item() <= T - 1 - 5
    # Past the end the last pose repeats (stopped at the goal): t = T-2 -> 1, 1, 1, 1, 1.
    last = ds[T - 5 - 2]
    np.testing.assert_allclose(last["action_label"][:, 0].numpy(), np.ones(5), atol=1e-6)
    # Trajectory b heads west (+y) while yawing left; first step rotated into its frame.
    b = ds[T - 5]
    t, yaw_t = 5, turn[5]
    dx = np.array([0.0, 0.25])
    x = math.cos(yaw_t) * dx[0] + math.sin(yaw_t) * dx[1]
    y = -math.sin(yaw_t) * dx[0] + math.cos(yaw_t) * dx[1]
    np.testing.assert_allclose(b["action_label"][0, :2].numpy(), [x / 0.25, y / 0.25], atol=1e-6)
    np.testing.assert_allclose(
        b["action_label"][0, 2].item(), math.cos(turn[t + 1] - yaw_t), atol=1e-6
    )
    # Negatives: distance 20, action mask 0, goal from the other trajectory.
    neg = ViNTDataset(tmp_path, p_negative=1.0, waypoint_spacing_m=0.25)
    sample = neg[3]
    assert sample["dist_label"].item() == 20.0 and sample["action_mask"].item() == 0.0
    # Deterministic per (seed, epoch, index).
    torch.testing.assert_close(ds[4]["dist_label"], ds[4]["dist_label"])


def test_static_context_samples_look_like_hovering_and_keep_their_labels(tmp_path: Path) -> None:
    from models.planner.dataset import hovered_context

    assert hovered_context(np.arange(10, 16), 2).tolist() == [10, 11, 12, 15, 15, 15]
    assert hovered_context(np.arange(10, 16), 5).tolist() == [15] * 6
    assert hovered_context(np.arange(10, 16), 9).tolist() == [15] * 6  # clipped
    T = 14
    _synthetic_traj(tmp_path / "a", np.stack([0.25 * np.arange(T), np.zeros(T)], 1), np.zeros(T))
    plain = ViNTDataset(tmp_path, p_negative=0.0, waypoint_spacing_m=0.25)
    hover = ViNTDataset(tmp_path, p_negative=0.0, waypoint_spacing_m=0.25, p_static_context=1.0)
    for i in range(len(plain)):
        want, got = plain[i], hover[i]
        ids = got["obs_ids"].tolist()
        assert ids[-1] == want["obs_ids"][-1] and ids != want["obs_ids"].tolist()
        k = ids.index(ids[-1])  # the hover starts here and lasts to the current frame
        assert ids[:k] == want["obs_ids"].tolist()[:k] and set(ids[k:]) == {ids[-1]}
        current = got["obs_img"][-3:]
        for j in range(k, 6):  # hovered context frames are the current image
            torch.testing.assert_close(got["obs_img"][3 * j : 3 * j + 3], current)
        for key in ("goal_img", "dist_label", "action_label", "action_mask"):
            torch.testing.assert_close(got[key], want[key])
    # A share of 0 draws nothing new: the samples are those from before the option existed.
    zero = ViNTDataset(tmp_path, p_negative=0.3, waypoint_spacing_m=0.25, p_static_context=0.0)
    some = ViNTDataset(tmp_path, p_negative=0.3, waypoint_spacing_m=0.25, p_static_context=0.5)
    hovered = 0
    for i in range(len(zero)):
        torch.testing.assert_close(zero[i]["dist_label"], some[i]["dist_label"])
        hovered += zero[i]["obs_ids"].tolist() != some[i]["obs_ids"].tolist()
    assert 0 < hovered < len(zero)
    with pytest.raises(ValueError, match="p_static_context"):
        ViNTDataset(tmp_path, p_static_context=1.5)


def test_flipped_samples_mirror_every_image_and_the_labels(tmp_path: Path) -> None:
    """A flipped sample is the plain one seen in a mirror: images flipped left-right, y and the
    heading's sine negated, distance unchanged, and its feature ids past the plain frames'."""
    T = 14
    turn = np.stack([0.25 * np.arange(T), 0.05 * np.arange(T) ** 2], 1)  # curves left
    yaws = np.arctan2(np.gradient(turn[:, 1]), np.gradient(turn[:, 0]))
    _synthetic_traj(tmp_path / "a", turn, yaws)
    plain = ViNTDataset(tmp_path, p_negative=0.2, waypoint_spacing_m=0.25)
    flipped = ViNTDataset(tmp_path, p_negative=0.2, waypoint_spacing_m=0.25, p_flip=1.0)
    assert flipped.frame_count == T
    for i in range(len(plain)):
        want, got = plain[i], flipped[i]
        torch.testing.assert_close(got["obs_img"], want["obs_img"].flip(-1))
        torch.testing.assert_close(got["goal_img"], want["goal_img"].flip(-1))
        torch.testing.assert_close(got["obs_ids"], want["obs_ids"] + T)
        for key in ("dist_label", "action_mask"):
            torch.testing.assert_close(got[key], want[key])
        mirror = torch.tensor([1.0, -1.0, 1.0, -1.0])
        torch.testing.assert_close(got["action_label"], want["action_label"] * mirror)
    assert (plain[3]["action_label"][:, 1] > 0).all()  # the curve: a left turn, mirrored right
    # A share of 0.5 flips some samples and leaves the rest as the plain dataset has them.
    some = ViNTDataset(tmp_path, p_negative=0.2, waypoint_spacing_m=0.25, p_flip=0.5)
    moved = [bool((some[i]["obs_ids"] != plain[i]["obs_ids"]).any()) for i in range(len(plain))]
    assert 0 < sum(moved) < len(plain)
    for i in (i for i, m in enumerate(moved) if not m):
        for key in ("obs_img", "goal_img", "action_label"):
            torch.testing.assert_close(some[i][key], plain[i][key])
    with pytest.raises(ValueError, match="p_flip"):
        ViNTDataset(tmp_path, p_flip=-0.1)


def test_start_samples_pad_the_context_like_the_planner_and_skip_recovery_data(
    tmp_path: Path,
) -> None:
    """Expert demonstrations also give t = 0..4 with the context padded by frame 0 (as
    VintPlanner pads it at take-off); recovery folders and folders of unknown origin do not."""
    import json

    T = 12
    line = np.stack([0.25 * np.arange(T), np.zeros(T)], 1)
    for name in ("expert", "recovery", "unknown"):
        _synthetic_traj(tmp_path / name / "a", line, np.zeros(T))
    (tmp_path / "expert" / "dataset.json").write_text(json.dumps({"rate_hz": 4.0}))
    meta = {"learner_checkpoint": "x.pt", "hand_overs": {"a": {"hand_over_frame": 5}}}
    (tmp_path / "recovery" / "dataset.json").write_text(json.dumps(meta))
    roots = [tmp_path / name for name in ("expert", "recovery", "unknown")]
    plain = ViNTDataset(roots, p_negative=0.0, waypoint_spacing_m=0.25)
    ds = ViNTDataset(roots, p_negative=0.0, waypoint_spacing_m=0.25, start_samples=1)
    assert ds.start_sample_count == 5 and len(ds) == len(plain) + 5 == 3 * (T - 5) + 5
    for i in range(len(plain)):  # the samples from before stay as they were
        torch.testing.assert_close(ds[i]["obs_ids"], plain[i]["obs_ids"])
        torch.testing.assert_close(ds[i]["dist_label"], plain[i]["dist_label"])
    for t in range(5):
        item = ds[len(plain) + t]
        assert item["obs_ids"].tolist() == [0] * (6 - t) + list(range(1, t + 1))
        expected = np.array([[k, 0.0, 1.0, 0.0] for k in range(1, 6)])
        np.testing.assert_allclose(item["action_label"].numpy(), expected, atol=1e-6)
        assert item["obs_img"].shape == (18, 64, 85)
    twice = ViNTDataset(roots, p_negative=0.0, waypoint_spacing_m=0.25, start_samples=2)
    assert twice.start_sample_count == 10 and len(twice) == len(plain) + 10
    with pytest.raises(ValueError, match="start_samples"):
        ViNTDataset(roots, start_samples=-1)


def test_frame_cache_serves_the_same_samples_as_decoding(tmp_path: Path) -> None:
    from models.planner.vint import resize_frames

    # Different lengths, so the two trajectories' random images differ (seeded by length).
    T, U = 9, 11
    _synthetic_traj(tmp_path / "a", np.stack([0.25 * np.arange(T), np.zeros(T)], 1), np.zeros(T))
    _synthetic_traj(tmp_path / "b", np.stack([np.zeros(U), 0.25 * np.arange(U)], 1), np.zeros(U))
    decoded = ViNTDataset(tmp_path, p_negative=0.5, waypoint_spacing_m=0.25)
    cached = ViNTDataset(tmp_path, p_negative=0.5, waypoint_spacing_m=0.25)
    frames = cached.load_frames_into_memory(chunk=4)  # chunks that do not divide the frames
    assert frames.shape == (T + U, 3, 64, 85) and frames.dtype == torch.uint8
    torch.testing.assert_close(frames[T], resize_frames(decode_frames([tmp_path / "b/0.jpg"]))[0])
    # One byte of rounding after the resize (upstream's PIL resize rounds too), over ImageNet std.
    for i in range(len(decoded)):
        want, got = decoded[i], cached[i]
        for key in ("obs_img", "goal_img"):
            torch.testing.assert_close(got[key], want[key], atol=0.6 / 255 / 0.224, rtol=0)
        torch.testing.assert_close(got["dist_label"], want["dist_label"])


@pytest.mark.render
def test_training_steps_checkpoint_and_resume(expert_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    argv = ["--data", str(expert_data), "--out", str(out), "--batch-size", "2"]
    assert train_mod.main([*argv, "--steps", "2"]) == 0
    state = torch.load(out / "last.pt", map_location="cpu", weights_only=True)
    assert state["step"] == 2 and len(state["losses"]) == 2
    assert all(math.isfinite(v) for row in state["losses"] for v in row)
    assert (out / "loss_curves.png").stat().st_size > 1000
    model = load_checkpoint(out / "vint_lite.pt")
    assert model.config.obs_encoder == "efficientnet-lite0"

    assert train_mod.main([*argv, "--steps", "3", "--resume", str(out / "last.pt")]) == 0
    resumed = torch.load(out / "last.pt", map_location="cpu", weights_only=True)
    assert resumed["step"] == 3 and [r[0] for r in resumed["losses"]] == [1, 2, 3]
    assert resumed["losses"][:2] == state["losses"]
    moved = any(not torch.equal(resumed["model"][k], state["model"][k]) for k in state["model"])
    assert moved  # the resumed step trained the loaded weights further


def test_init_starts_a_new_run_from_a_model_file(expert_data: Path, tmp_path: Path) -> None:
    """--init copies a model file's weights (step 0, fresh optimizer); lr 0 keeps them, so the
    new run's parameters are the file's. A file of another shape is refused by name."""
    first = tmp_path / "first"
    argv = ["--data", str(expert_data), "--batch-size", "2", "--steps", "2"]
    assert train_mod.main([*argv, "--out", str(first)]) == 0
    stored = torch.load(first / "vint_lite.pt", map_location="cpu", weights_only=True)
    source = {  # the trained parameters the file holds (unused templates are rebuilt at random)
        k: v
        for k, v in load_checkpoint(first / "vint_lite.pt").named_parameters()
        if k in stored["state_dict"]
    }
    assert any(k.startswith("goal_encoder.") for k in source)

    default = yaml.safe_load(Path(train_mod.__file__).with_name("train_config.yaml").read_text())
    frozen_lr = tmp_path / "lr0.yaml"
    frozen_lr.write_text(yaml.safe_dump({**default, "lr": 0.0, "weight_decay": 0.0}))
    second = tmp_path / "second"
    init = ["--init", str(first / "vint_lite.pt")]
    assert train_mod.main([*argv, "--config", str(frozen_lr), "--out", str(second), *init]) == 0
    state = torch.load(second / "last.pt", map_location="cpu", weights_only=True)
    assert state["step"] == 2 and [r[0] for r in state["losses"]] == [1, 2]
    for key, value in source.items():  # parameters: BatchNorm statistics move in any forward
        torch.testing.assert_close(state["model"][key], value.detach())
    # The new file records where its weights came from; a resumed fine-tune keeps that.
    lineage = {"file": str(first / "vint_lite.pt"), "step": 2, "data": str(expert_data)}
    lineage["trajectories"] = 2
    assert read_meta(second / "vint_lite.pt")["init"] == lineage
    assert (
        train_mod.main([*argv[:-1], "3", "--out", str(second), "--resume", str(second / "last.pt")])
        == 0
    )
    assert read_meta(second / "vint_lite.pt")["init"] == lineage
    assert "init" not in read_meta(first / "vint_lite.pt")

    (tmp_path / "none.yaml").write_text("{}\n")
    narrow = tmp_path / "narrow.yaml"
    narrow.write_text(yaml.safe_dump({**default, "encoding_size": 128}))
    with pytest.raises(ValueError, match=r"vint_lite\.pt: does not fit the configured model"):
        train_mod.train(
            train_mod.load_config(narrow, {"steps": 1, "batch_size": 2}),
            expert_data,
            tmp_path / "third",
            init=first / "vint_lite.pt",
        )
    unfrozen = tmp_path / "unfrozen"  # DEFAULTS: the observation encoder trains
    assert (
        train_mod.main([*argv, "--config", str(tmp_path / "none.yaml"), "--out", str(unfrozen)])
        == 0
    )
    with pytest.raises(ValueError, match="not the shipped ImageNet one"):
        train_mod.train(
            train_mod.load_config(None, {"steps": 1, "batch_size": 2, "freeze_obs_encoder": True}),
            expert_data,
            tmp_path / "refrozen",
            init=unfrozen / "vint_lite.pt",
        )
    with pytest.raises(ValueError, match="not both"):
        train_mod.train(
            train_mod.load_config(None, {"steps": 1}),
            expert_data,
            tmp_path / "fourth",
            resume=first / "last.pt",
            init=first / "vint_lite.pt",
        )


def test_vint_loss_masks_negative_actions() -> None:
    dist = torch.tensor([[1.0], [3.0]])
    actions = torch.zeros(2, 5, 4)
    batch = {
        "dist_label": torch.tensor([1.0, 3.0]),
        "action_label": torch.stack([torch.zeros(5, 4), torch.full((5, 4), 100.0)]),
        "action_mask": torch.tensor([1.0, 0.0]),
    }
    total, d, a = train_mod.vint_loss(dist, actions, batch, alpha=0.5)
    assert d.item() == 0.0 and a.item() == 0.0 and total.item() == 0.0
    batch["action_mask"] = torch.tensor([1.0, 1.0])
    _, _, a = train_mod.vint_loss(dist, actions, batch, alpha=0.5)
    assert a.item() == pytest.approx(10000.0 / 2.01, rel=1e-6)


@pytest.mark.render
def test_frozen_encoder_training_writes_a_compact_checkpoint(
    expert_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The default config: cached frozen ImageNet features, fp16 file without shipped weights."""
    from models.planner import checkpoint as ckpt
    from models.planner.vint import lite0_imagenet_state_dict

    cfg = train_mod.load_config(
        Path(train_mod.__file__).with_name("train_config.yaml"),
        {"steps": 3, "batch_size": 4, "checkpoint_every": 2},
    )
    assert cfg["freeze_obs_encoder"] and cfg["checkpoint_dtype"] == "float16"
    result = train_mod.train(cfg, expert_data, tmp_path / "run")
    blob = torch.load(result["final"], map_location="cpu", weights_only=True)
    keys = set(blob["state_dict"])
    assert not any(k.startswith(("obs_encoder.", "decoder.sa_layer.")) for k in keys)
    assert any(k.startswith("goal_encoder.") for k in keys)
    assert {v.dtype for v in blob["state_dict"].values() if v.is_floating_point()} == {
        torch.float16
    }
    assert blob["meta"]["frame_rate_hz"] == 4.0 and blob["meta"]["waypoint_spacing_m"] == 0.25

    model = load_checkpoint(result["final"])
    imagenet = lite0_imagenet_state_dict()
    for key, value in model.obs_encoder.state_dict().items():
        torch.testing.assert_close(value, imagenet[key])  # rebuilt from the package
    trained = torch.load(result["last"], map_location="cpu", weights_only=True)["model"]
    for key, value in model.state_dict().items():
        if key.startswith("goal_encoder._conv_stem") or key.startswith("dist_predictor"):
            torch.testing.assert_close(value, trained[key], atol=2e-3, rtol=2e-3)

    monkeypatch.setattr(ckpt, "lite0_weights_sha256", lambda: "0" * 64)
    with pytest.raises(ckpt.ModelUnavailable, match="sha256 mismatch"):
        load_checkpoint(result["final"])


@pytest.mark.render
def test_frozen_encoder_training_caches_flipped_features_after_the_plain_ones(
    expert_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With flipped samples the feature cache holds every frame twice, plain then mirrored, so
    a flipped sample's ids (offset by the frame count) look up its mirrored frame's features."""
    from models.planner.vint import LITE0, ViNTConfig, build_vint

    model = build_vint(ViNTConfig(obs_encoder=LITE0, obs_encoding_size=256), pretrained=False)
    frames = torch.randint(0, 256, (5, 3, 64, 85), dtype=torch.uint8)
    cpu = torch.device("cpu")
    torch.testing.assert_close(  # batches flipped one at a time: the same as flipping all
        train_mod.encode_dataset_frames(model, frames, cpu, batch_size=2, mirrored=True),
        train_mod.encode_dataset_frames(model, frames.flip(-1), cpu),
    )
    calls: list[tuple[int, bool, torch.Tensor]] = []
    real_encode = train_mod.encode_dataset_frames

    def spy(*args: object, **kwargs: object) -> torch.Tensor:
        features = real_encode(*args, **kwargs)
        calls.append((len(args[1]), bool(kwargs.get("mirrored", False)), features))
        return features

    cached: list[torch.Tensor] = []

    class Cached(train_mod.CachedObsViNT):
        def __init__(
            self, model: torch.nn.Module, features: torch.Tensor, from_block: int | None
        ) -> None:
            super().__init__(model, features, from_block)
            cached.append(features)

    monkeypatch.setattr(train_mod, "encode_dataset_frames", spy)
    monkeypatch.setattr(train_mod, "CachedObsViNT", Cached)
    cfg = train_mod.load_config(
        Path(train_mod.__file__).with_name("train_config.yaml"),
        {"steps": 2, "batch_size": 4, "checkpoint_every": 2, "p_flip": 0.5},
    )
    result = train_mod.train(cfg, expert_data, tmp_path / "run")
    (n, first_mirrored, plain), (m, second_mirrored, mirrored) = calls
    assert n == m > 20 and (first_mirrored, second_mirrored) == (False, True)
    assert not torch.allclose(plain, mirrored)  # the mirrored views are encoded, not copied
    torch.testing.assert_close(cached[0], torch.cat([plain, mirrored]))  # plain first
    assert read_meta(result["final"])["train_config"]["p_flip"] == 0.5


@pytest.mark.render
def test_training_the_last_encoder_blocks_stores_them_and_ships_the_rest(
    expert_data: Path, tmp_path: Path
) -> None:
    """train_obs_blocks: the cache holds the maps entering the trained blocks, the file stores
    those blocks and the head, the loaded frozen part is ImageNet's, and a file whose blocks
    were trained cannot start a run that would freeze (and so drop) them."""
    from models.planner.vint import lite0_imagenet_state_dict

    cfg = train_mod.load_config(
        Path(train_mod.__file__).with_name("train_config.yaml"),
        {"steps": 3, "batch_size": 4, "checkpoint_every": 3, "train_obs_blocks": 2, "lr": 1e-3},
    )
    result = train_mod.train(cfg, expert_data, tmp_path / "run")
    blob = torch.load(result["final"], map_location="cpu", weights_only=True)
    stored = {k for k in blob["state_dict"] if k.startswith("obs_encoder.")}
    assert stored and all(
        k.startswith(("obs_encoder._blocks.14.", "obs_encoder._blocks.15.", "obs_encoder._conv_"))
        or k.startswith("obs_encoder._bn1.")
        for k in stored
    )
    assert "obs_encoder._blocks.13." in blob["shipped"] and len(blob["shipped"]) == 16

    model = load_checkpoint(result["final"])
    trained = torch.load(result["last"], map_location="cpu", weights_only=True)["model"]
    imagenet = lite0_imagenet_state_dict()
    for key, value in model.obs_encoder.state_dict().items():
        if key.startswith(("_blocks.14.", "_blocks.15.", "_conv_head.", "_bn1.")):
            torch.testing.assert_close(value, trained[f"obs_encoder.{key}"], atol=2e-3, rtol=2e-3)
        else:
            torch.testing.assert_close(value, imagenet[key])  # rebuilt from the package
    head = "obs_encoder._conv_head.weight"
    assert not torch.allclose(trained[head], imagenet[head.removeprefix("obs_encoder.")])
    # Batch-norm statistics of the trained blocks stay ImageNet's (eval mode, as at inference).
    stats = "obs_encoder._blocks.15._bn0.running_mean"
    torch.testing.assert_close(trained[stats], imagenet[stats.removeprefix("obs_encoder.")])

    refreeze = train_mod.load_config(
        Path(train_mod.__file__).with_name("train_config.yaml"), {"steps": 1, "batch_size": 2}
    )
    with pytest.raises(ValueError, match=r"_blocks\.14\..* differs\); fine-tune it with"):
        train_mod.train(refreeze, expert_data, tmp_path / "refrozen", init=result["final"])


def test_trunk_split_at_any_block_is_the_whole_trunk() -> None:
    from models.planner.vint import (
        LITE0,
        ViNTConfig,
        build_vint,
        pool_features,
        shipped_obs_prefixes,
        trunk_from,
        trunk_until,
    )

    encoder = build_vint(ViNTConfig(obs_encoder=LITE0), pretrained=False).obs_encoder.eval()
    images = torch.randn(2, 3, 64, 85)
    with torch.no_grad():
        whole = pool_features(encoder, images)
        for block in (0, 11, 16):
            split = trunk_from(encoder, trunk_until(encoder, images, block), block)
            torch.testing.assert_close(split, whole)
    assert shipped_obs_prefixes(0) == ("obs_encoder.",)
    assert shipped_obs_prefixes(16) == ("obs_encoder._conv_stem.", "obs_encoder._bn0.")
    with pytest.raises(ValueError, match=r"0\.\.16"):
        shipped_obs_prefixes(17)


def test_train_obs_blocks_needs_a_frozen_encoder() -> None:
    with pytest.raises(ValueError, match="train_obs_blocks needs freeze_obs_encoder"):
        train_mod.load_config(None, {"train_obs_blocks": 3})
    with pytest.raises(ValueError, match=r"integer 0\.\.16"):
        train_mod.load_config(None, {"freeze_obs_encoder": True, "train_obs_blocks": 20})


def test_freeze_needs_the_pretrained_lite_model() -> None:
    with pytest.raises(ValueError, match="freeze_obs_encoder needs"):
        train_mod.load_config(None, {"freeze_obs_encoder": True, "model": "vint"})
    with pytest.raises(ValueError, match="checkpoint_dtype"):
        train_mod.load_config(None, {"checkpoint_dtype": "int8"})


def test_lr_schedule_is_constant_then_cosine_and_resumable() -> None:
    cfg = train_mod.load_config(None, {"lr": 1e-3, "steps": 100, "lr_decay_start": 60})
    assert train_mod.lr_at(0, cfg) == train_mod.lr_at(59, cfg) == 1e-3
    assert train_mod.lr_at(80, cfg) == pytest.approx(1e-3 * (0.1 + 0.9 * 0.5))
    assert train_mod.lr_at(100, cfg) == pytest.approx(1e-4)
    values = [train_mod.lr_at(s, cfg) for s in range(60, 101)]
    assert values == sorted(values, reverse=True)
    assert train_mod.lr_at(50, train_mod.load_config(None, {"lr": 1e-3})) == 1e-3  # no decay


def test_finetune_config_is_the_training_config_with_a_shorter_lower_schedule() -> None:
    """The shipped fine-tune config (README, model card) loads and changes only the schedule
    and the share of hovered-context samples (the committed checkpoint's last fine-tune)."""
    here = Path(train_mod.__file__).parent
    base = train_mod.load_config(here / "train_config.yaml")
    fine = train_mod.load_config(here / "finetune_config.yaml")
    changed = {k for k in base if base[k] != fine[k]}
    assert changed == {"lr", "steps", "lr_decay_start", "p_static_context"}
    assert base["p_static_context"] == 0.0 < fine["p_static_context"] < 0.5
    assert fine["lr"] < base["lr"] and fine["lr_decay_start"] < fine["steps"] < base["steps"]
