"""Episode format round trip, atomicity, bad files, windows, augmentation, splits and summary."""
import io
import math
import shutil
from contextlib import redirect_stdout

import h5py
import numpy as np
import pytest

from traversability.augment import AugmentConfig, Transform2D, sample_transform
from traversability.dataset import main
from traversability.episode_format import DatasetFormatError, EpisodeMeta
from traversability.episode_reader import Episode, open_dataset, split_episodes
from traversability.episode_writer import EpisodeData, EpisodeWriter, write_episode
from traversability.windows import FrameDataset, WindowConfig, WindowDataset, torch_dataset
from traversability.grid import grid_preset
from traversability.labels import cost_from_imu, rasterise_labels, world_to_vehicle

G, FS, V = 9.81, 200.0, 5.0
BUMP_X = 60.0  # world x of the bump centre, m
CLASSES = ("unpaved", "rough", "grassland")
GRID = grid_preset("cpu")


def _bump_z(x):
    return 0.08 * np.exp(-((x - BUMP_X) ** 2) / (2 * 0.3**2))


def _ground():
    """World ground points: sparse everywhere, dense (5 cm) over the bump."""
    xs, ys = np.meshgrid(np.arange(-20, 250, 1.0), np.arange(-12, 12, 1.0), indexing="ij")
    bx, by = np.meshgrid(np.arange(BUMP_X - 3, BUMP_X + 3, 0.05), np.arange(-1.5, 1.5, 0.05), indexing="ij")
    xy = np.concatenate([np.stack([xs.ravel(), ys.ravel()], 1), np.stack([bx.ravel(), by.ravel()], 1)])
    return np.column_stack([xy, _bump_z(xy[:, 0])])


def synthetic_episode(duration=30.0, gap=None, x0=0.0):
    """Straight drive along +x at 5 m/s over one bump; a_z from the road profile under both axles."""
    ft = np.round(np.arange(0.0, duration, 0.1), 6)
    if gap is not None:
        ft = ft[(ft < gap[0]) | (ft >= gap[1])]
    pose = np.zeros((ft.size, 6))
    pose[:, 0] = x0 + V * ft
    t = np.arange(0.0, duration, 1 / FS)
    x = x0 + V * t
    zpp = np.gradient(np.gradient(_bump_z(x + 1.45) + _bump_z(x - 1.45), x), x)
    imu = np.zeros((t.size, 7))
    imu[:, 0], imu[:, 3] = t, G + V**2 * zpp / 2
    ground = _ground()
    pts = []
    for p in pose:
        v = world_to_vehicle(ground[:, :2], p)
        keep = (v[:, 0] >= 0) & (v[:, 0] < 51.2) & (np.abs(v[:, 1]) < 25.6)
        pts.append(np.column_stack([v[keep], ground[keep, 2]]).astype(np.float32))
    cls = np.where(pose[:, 0] < BUMP_X, 0, 1)
    tt = np.arange(0, duration, 0.01)
    tpose = np.zeros((tt.size, 6))
    tpose[:, 0] = x0 + V * tt
    return EpisodeData(ft, pose, np.tile([V, 0.0], (ft.size, 1)), cls, pts, imu, tt, tpose)


META = EpisodeMeta(terrain_classes=CLASSES, seed=3, scene="straight", class_mix={"unpaved": 0.6, "rough": 0.4},
                   vehicle={"mass": 1800.0})


@pytest.fixture(scope="module")
def episode_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("ds")
    write_episode(d / "ep0.h5", synthetic_episode(), META)
    write_episode(d / "ep1.h5", synthetic_episode(duration=24.0, gap=(12.0, 13.0), x0=-10.0), META)
    return d


def test_round_trip(episode_dir):
    data = synthetic_episode()
    ep = Episode(episode_dir / "ep0.h5")
    assert ep.n_frames == data.frame_t.size and ep.class_names == CLASSES
    np.testing.assert_array_equal(ep.t, data.frame_t)
    np.testing.assert_array_equal(ep.pose, data.frame_pose)
    np.testing.assert_array_equal(ep.terrain_class, data.frame_class)
    np.testing.assert_allclose(ep.speed, V)
    for k in (0, 17, ep.n_frames - 1):
        np.testing.assert_array_equal(ep.points(k), data.points[k])
    np.testing.assert_array_equal(ep.imu, data.imu)
    np.testing.assert_allclose(ep.cost, cost_from_imu(data.imu)[1], rtol=1e-6)
    assert ep.attrs["seed"] == 3 and ep.attrs["scene"] == "straight" and "mass" in ep.attrs["vehicle"]
    # frame 0 sees the bump under the wheels at x ~ 60 m ahead; the frame at 6 s at ~30 m ahead
    for k, ahead in ((0, BUMP_X), (60, BUMP_X - 30.0)):
        lab = ep.label_points(k, 0.0, 30.0)
        hot = lab[lab[:, 2] > 0.5 * lab[:, 2].max()]
        # all four patches get each sample, so the bump smears over +- one wheelbase (2.9 m)
        assert ahead - 4.5 < hot[:, 0].min() and hot[:, 0].max() < ahead + 4.5
        assert abs(np.median(hot[:, 0]) - ahead) < 0.5
        assert np.all(np.abs(np.abs(hot[:, 1]) - 0.825) < 0.3)
    ep.close()


def test_windows_never_cross_a_sequence_end(episode_dir):
    ds = open_dataset(episode_dir)
    assert ds.bad == [] and len(ds.episodes) == 2
    cfg = WindowConfig()
    wd = WindowDataset(ds.episodes, cfg, GRID)
    per_ep = {0: 0, 1: 0}
    for ei, tr, ev, t in wd.index:
        ep = ds.episodes[ei]
        per_ep[ei] += 1
        assert len(tr) == cfg.n_train and len(ev) == cfg.n_eval
        assert t - cfg.past_s >= ep.t[0] and t + cfg.future_s <= ep.t[-1] + 1e-9
        assert np.all((ep.t[tr] > t - cfg.past_s - 1e-9) & (ep.t[tr] <= t + 1e-9))
        assert np.all((ep.t[ev] > t) & (ep.t[ev] <= t + cfg.future_s + 1e-9))
        assert np.all(np.diff(ep.t[np.concatenate([tr, ev])]) > 0)
        assert not (t - cfg.past_s < 12.5 < t + cfg.future_s and ei == 1)  # ep1 has a gap at 12-13 s
    assert per_ep[0] == 14  # t_ref = 8 .. 21 s in a 29.9 s episode
    assert per_ep[1] == 0  # 24 s with a gap in the middle: no window fits on either side
    train, ev = wd.load(0, np.random.default_rng(0))
    assert train.cost.shape == (8, *GRID.shape) and train.mask.dtype == bool
    assert np.all(train.transform == ev.transform)  # one augmentation per window
    np.testing.assert_allclose(train.speed, V)
    # label_mode "window": the meta-eval span of window t=8 drives over the bump (x 40..80 m)...
    i = [k for k, (ei, *_r, t) in enumerate(wd.index) if ei == 0 and t == 8.0][0]
    noaug = WindowDataset(ds.episodes, cfg, GRID, augment=None)
    tr, ev = noaug.load(i, np.random.default_rng(0))
    assert ev.cost.max() > 0.5 * ds.episodes[0].cost.max() and tr.cost.max() < 0.1 * ev.cost.max()


def test_augmentation_moves_labels_with_points(episode_dir):
    ep = Episode(episode_dir / "ep0.h5")
    k = 80  # bump ~20 m ahead
    pts, lab = ep.points(k), ep.label_points(k, 0.0, 30.0)
    hot = lab[lab[:, 2] > 0.5 * lab[:, 2].max()]
    # points lying on a strongly labelled contact patch
    d = np.min(np.hypot(pts[:, None, 0] - hot[None, :, 0], pts[:, None, 1] - hot[None, :, 1]), axis=1)
    on = np.flatnonzero(d < 0.03)
    assert on.size > 20
    rng = np.random.default_rng(7)

    def under_label(tf_pts, tf_lab):
        """(fraction of the points in labelled cells, their mean cell cost / mean labelled cost)"""
        c, m = rasterise_labels(tf_lab.apply(lab), GRID)
        i, j, v = GRID.cell_index(tf_pts.apply(pts)[on])
        inside = v & m[i, j]
        return inside.mean(), c[i[inside], j[inside]].mean() / c[m].mean() if inside.any() else 0.0

    for _ in range(6):
        tf = sample_transform(rng, AugmentConfig(flip_p=0.5))
        frac, contrast = under_label(tf, tf)
        assert frac > 0.95 and contrast > 3.0
    # control: moving the points but not the labels loses the correspondence
    assert under_label(Transform2D(True, 0.5, 3.0, -2.0), Transform2D(False, 0.0, 0.0, 0.0))[0] < 0.2
    ep.close()


def test_interrupted_writes_lose_no_finished_episode(tmp_path):
    data = synthetic_episode(duration=12.0)
    write_episode(tmp_path / "done.h5", data, META)
    with pytest.raises(RuntimeError, match="crash"):
        with EpisodeWriter(tmp_path / "crashed.h5", META) as w:
            w.add_frame(0.0, data.frame_pose[0], data.frame_velocity[0], data.points[0], 0)
            raise RuntimeError("simulated crash")
    assert not (tmp_path / "crashed.h5").exists() and not (tmp_path / "crashed.h5.tmp").exists()
    # a process killed mid-episode leaves only a .tmp (never closed writer)
    w = EpisodeWriter(tmp_path / "killed.h5", META)
    w.add_frame(0.0, data.frame_pose[0], data.frame_velocity[0], data.points[0], 0)
    w._f.flush()
    assert (tmp_path / "killed.h5.tmp").exists() and not (tmp_path / "killed.h5").exists()
    # ...and an unfinished file copied under a final name is refused, naming it
    shutil.copy(tmp_path / "killed.h5.tmp", tmp_path / "copied.h5")
    with pytest.warns(UserWarning, match="copied.h5"):
        ds = open_dataset(tmp_path)
    assert [e.path.name for e in ds.episodes] == ["done.h5"]
    assert len(ds.bad) == 1 and "copied.h5" in ds.bad[0]
    w.abort()
    assert not (tmp_path / "killed.h5.tmp").exists()


def test_truncated_and_foreign_files_name_the_file(tmp_path, episode_dir):
    shutil.copy(episode_dir / "ep0.h5", tmp_path / "good.h5")
    raw = (episode_dir / "ep0.h5").read_bytes()
    (tmp_path / "cut.h5").write_bytes(raw[: len(raw) // 2])
    with h5py.File(tmp_path / "foreign.h5", "w") as f:
        f["data"] = np.arange(10)
    (tmp_path / "text.h5").write_text("not hdf5")
    for name in ("cut.h5", "foreign.h5", "text.h5"):
        with pytest.raises(DatasetFormatError, match=name):
            Episode(tmp_path / name)
    with pytest.warns(UserWarning):
        ds = open_dataset(tmp_path)
    assert [e.path.name for e in ds.episodes] == ["good.h5"]
    assert sorted(m.split(":")[0].rsplit("/", 1)[-1] for m in ds.bad) == ["cut.h5", "foreign.h5", "text.h5"]
    assert isinstance(DatasetFormatError("x"), ValueError)


def test_compressed_episode_round_trips(tmp_path):
    data = synthetic_episode(duration=12.0)
    with EpisodeWriter(tmp_path / "z.h5", META, compression="lzf") as w:
        for k in range(data.frame_t.size):
            w.add_frame(float(data.frame_t[k]), data.frame_pose[k], data.frame_velocity[k], data.points[k],
                        int(data.frame_class[k]))
        w.add_imu(data.imu[:1000])
        w.add_imu(data.imu[1000:])
    ep = Episode(tmp_path / "z.h5")
    np.testing.assert_array_equal(ep.points(5), data.points[5])
    np.testing.assert_array_equal(ep.imu, data.imu)
    assert ep.labels.t.size > 0  # labels fall back to the frame poses without add_pose


def test_writer_rejects_bad_input(tmp_path):
    data = synthetic_episode(duration=2.0)
    with EpisodeWriter(tmp_path / "a.h5", META) as w:
        with pytest.raises(ValueError, match="points"):
            w.add_frame(0.0, data.frame_pose[0], data.frame_velocity[0], np.full((3, 3), np.nan), 0)
        with pytest.raises(ValueError, match="terrain_class"):
            w.add_frame(0.0, data.frame_pose[0], data.frame_velocity[0], data.points[0], 9)
        w.abort()
    with pytest.raises(ValueError, match="terrain_classes"):
        EpisodeMeta(terrain_classes=())


def test_splits_by_episode():
    paths = [f"d/ep{i:02d}.h5" for i in range(20)]
    a = split_episodes(paths, {"train": 0.8, "val": 0.1, "test": 0.1}, seed=5)
    b = split_episodes(list(reversed(paths)), {"train": 0.8, "val": 0.1, "test": 0.1}, seed=5)
    assert a == b and [len(v) for v in a.values()] == [16, 2, 2]
    flat = [p for v in a.values() for p in v]
    assert len(set(flat)) == 20
    assert split_episodes(paths, {"train": 0.8, "val": 0.1, "test": 0.1}, seed=6) != a


def test_summary_and_frames_and_torch(episode_dir):
    out = io.StringIO()
    with redirect_stdout(out):
        assert main(["summary", str(episode_dir)]) == 0
    text = out.getvalue()
    for cat in ("unpaved", "grassland", "profiled_road", "rough"):
        assert cat in text
    row = [ln.split() for ln in text.splitlines() if ln.startswith("unpaved")][0]
    # unpaved while x < 60 m: ep0 0..12 s, ep1 (x0=-10) 0..14 s -> 26 s
    assert float(row[1]) == pytest.approx(26.0, abs=0.3)
    ds = open_dataset(episode_dir)
    fd = FrameDataset(ds.episodes, GRID)
    assert len(fd) == sum(e.n_frames for e in ds.episodes)
    fs = fd.load(3, np.random.default_rng(1))
    assert fs.cost.shape == (1, *GRID.shape)
    td = torch_dataset(WindowDataset(ds.episodes, WindowConfig(), GRID), seed=0)
    a, b = td[2], td[2]
    assert a[0]["cost"].shape == (8, *GRID.shape) and len(a[1]["points"]) == 8
    assert bool((a[0]["cost"] == b[0]["cost"]).all())
    import torch

    batch = next(iter(torch.utils.data.DataLoader(td, batch_size=2, collate_fn=list)))
    assert len(batch) == 2 and batch[0][0]["mask"].dtype == torch.bool
    with pytest.raises(FileNotFoundError):
        open_dataset(episode_dir / "missing")
    td.set_epoch(1)
    assert math.isfinite(float(td[2][1]["speed"][0]))
