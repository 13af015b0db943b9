"""preprocess(): grids of hand-placed vehicles, targets and neighbours, labels, split rule, determinism, atomic
write, manifest, C++ vs NumPy parity, and the ``pip-native preprocess`` command line."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from pip_native import cli
from pip_native.data import format as fmt
from pip_native.data import preprocess, read_manifest
from pip_native.data import preprocessing as prep_mod
from pip_native.data.synthetic import highway_tracks, write_ngsim_txt
from pip_native.io import Tracks

DATA = Path(__file__).resolve().parent / "data"
LANE_W = 3.66


def lane_centre(lane):
    return (lane - 0.5) * LANE_W


def make_tracks(specs, road_names=("test/road",)) -> Tracks:
    """Tracks at 10 Hz from specs: id, lat (number or f(t)), lon (f(t)), lane (number or f(t)), t0, t1 [s],
    road, length, speed (f(t), default the derivative of lon by finite difference)."""
    cols = {k: [] for k in ("road", "vehicle", "time", "lat", "lon", "lane", "length", "width", "cls", "speed")}
    for s in specs:
        frames = np.arange(round(s.get("t0", 0.0) * 10), round(s.get("t1", 12.0) * 10) + 1)
        t = frames / 10.0

        def val(key, default=None):
            v = s.get(key, default)
            return np.asarray(v(t), dtype=float) if callable(v) else np.full(t.shape, v, dtype=float)

        lon = val("lon")
        cols["road"].append(np.full(t.shape, s.get("road", 0)))
        cols["vehicle"].append(np.full(t.shape, s["id"]))
        cols["time"].append(t)
        cols["lat"].append(val("lat"))
        cols["lon"].append(lon)
        cols["lane"].append(val("lane").astype(np.int64))
        cols["length"].append(val("length", 4.5))
        cols["width"].append(val("width", 1.8))
        cols["cls"].append(np.full(t.shape, 2))
        cols["speed"].append(val("speed", 20.0))
    return Tracks(**{k: np.concatenate(v) for k, v in cols.items()}, road_names=road_names).sorted()


def lin(y0, v):
    return lambda t: y0 + v * t


#: ego E (1), A ahead (2), B left-behind (3), D right-beside (4), C far ahead (5), F late to appear (6)
GRID_SCENE = [
    dict(id=1, lat=lane_centre(2), lane=2, lon=lin(100, 20)),
    dict(id=2, lat=lane_centre(2), lane=2, lon=lin(110, 20)),
    dict(id=3, lat=lane_centre(1), lane=1, lon=lin(95, 20)),
    dict(id=4, lat=lane_centre(3), lane=3, lon=lin(100, 20)),
    dict(id=5, lat=lane_centre(2), lane=2, lon=lin(145, 20)),
    dict(id=6, lat=lane_centre(3), lane=3, lon=lin(88, 20), t0=5.0),
]


def pip_cell(dx, dy):
    row = int(np.floor((dy + 30.48) / 2.4384))
    col = int(np.floor((dx + 5.334) / 2.1336))
    return col * 25 + row


def lane_cell(dlane, dy):
    return (dlane + 1) * 13 + int(np.floor((dy + 6.5 * 4.572) / 4.572))


def load(path) -> dict:
    return {k: np.load(Path(path) / f"{k}.npy") for k in read_manifest(path)["arrays"]}


def row_of(a, vehicle, frame):
    (r,) = np.flatnonzero((a["row_vehicle"] == vehicle) & (a["row_frame"] == frame))
    return int(r)


def sample_of(a, vehicle, frame):
    r = row_of(a, vehicle, frame)
    (s,) = np.flatnonzero(a["sample_row"] == r)
    return int(s)


def targets_of(a, s):
    lo, hi = a["target_offsets"][s], a["target_offsets"][s + 1]
    return {
        int(a["row_vehicle"][r]): (int(c), int(t))
        for r, c, t in zip(a["target_row"][lo:hi], a["target_cell"][lo:hi], range(lo, hi))
    }


def nbrs_of(a, row, prefix="nbr"):
    lo, hi = a[f"{prefix}_offsets"][row], a[f"{prefix}_offsets"][row + 1]
    return {int(a["row_vehicle"][r]): int(c) for r, c in zip(a[f"{prefix}_row"][lo:hi], a[f"{prefix}_cell"][lo:hi])}


@pytest.fixture(scope="module")
def grid_ds(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid") / "ds"
    preprocess(make_tracks(GRID_SCENE), out, progress=False)
    return load(out)


# ------------------------------------------------------------------------------------------ grids and membership


def test_targets_of_hand_placed_vehicles(grid_ds):
    a = grid_ds
    s = sample_of(a, 1, 30)
    t = targets_of(a, s)
    # A ahead (10 m), B one lane left 5 m behind, D one lane right alongside; C 45 m ahead is outside, F has 1 s
    # of history only, the ego itself is never a target
    assert {k: v[0] for k, v in t.items()} == {2: pip_cell(0, 10), 3: pip_cell(-LANE_W, -5), 4: pip_cell(LANE_W, 0)}
    assert pip_cell(0, 10) == 66 and pip_cell(-LANE_W, -5) == 10 and pip_cell(LANE_W, 0) == 112
    # targets are rows at the sample's frame
    lo, hi = a["target_offsets"][s], a["target_offsets"][s + 1]
    assert (a["row_frame"][a["target_row"][lo:hi]] == 30).all()
    assert (a["row_before"][a["target_row"]] >= 15).all()


def test_neighbours_include_ego_and_short_histories(grid_ds):
    a = grid_ds
    s = sample_of(a, 1, 30)
    t = targets_of(a, s)
    ra = row_of(a, 2, 30)
    nb = nbrs_of(a, ra)
    # target A's own grid: the ego behind it, B, D, and F (1 s of history: a neighbour, though not a target)
    assert nb == {1: pip_cell(0, -10), 3: pip_cell(-LANE_W, -15), 4: pip_cell(LANE_W, -10), 6: pip_cell(LANE_W, -22)}
    assert 2 not in nb
    # the ego as the neighbour of B (one lane right, 5 m ahead of it) and of D (one lane left, alongside)
    assert nbrs_of(a, row_of(a, 3, 30))[1] == pip_cell(LANE_W, 5)
    assert nbrs_of(a, row_of(a, 4, 30))[1] == pip_cell(-LANE_W, 0)
    assert set(t) == {2, 3, 4}
    # the CS-LSTM lane grid: one column per lane, 15 ft cells
    assert nbrs_of(a, ra, "lane_nbr") == {
        1: lane_cell(0, -10),
        3: lane_cell(-1, -15),
        4: lane_cell(1, -10),
        6: lane_cell(1, -22),
    }
    # neighbour lists exist only for target rows
    is_target = np.zeros(a["row_frame"].shape[0], bool)
    is_target[a["target_row"]] = True
    counts = np.diff(a["nbr_offsets"])
    assert (counts[~is_target] == 0).all() and (counts[is_target] > 0).all()


def test_samples_without_target_are_dropped(grid_ds):
    a = grid_ds
    egos = a["row_vehicle"][a["sample_row"]]
    # C (5) has nobody within 30 m; F (6) never has 3 s of history and 5 s of future
    assert set(np.unique(egos)) == {1, 2, 3, 4}
    for v in (1, 2, 3, 4):
        assert np.array_equal(np.sort(a["row_frame"][a["sample_row"][egos == v]]), np.arange(15, 36))
    assert (np.diff(a["target_offsets"]) > 0).all()
    ego_rows = np.repeat(a["sample_row"], np.diff(a["target_offsets"]))
    assert not (ego_rows == a["target_row"]).any()


def test_stride_keeps_every_kth_frame(tmp_path):
    preprocess(make_tracks(GRID_SCENE), tmp_path / "ds", stride=5, grid="pip", progress=False)
    a = load(tmp_path / "ds")
    assert set(np.unique(a["row_frame"][a["sample_row"]])) == {15, 20, 25, 30, 35}
    assert "lane_nbr_row" not in a and "nbr_row" in a


def test_lane_grid_only(tmp_path):
    m = preprocess(make_tracks(GRID_SCENE), tmp_path / "ds", grid="lane", progress=False)
    assert "lane_nbr_row" in m["arrays"] and "nbr_row" not in m["arrays"]


# -------------------------------------------------------------------------------------------------------- labels


def test_maneuver_labels(tmp_path):
    stop_at = 6.0

    def braking(t):  # 20 m/s until 6 s, then 6 m/s^2 to a standstill
        tb = np.clip(t - stop_at, 0, 20 / 6)
        return 120 + 20 * np.minimum(t, stop_at) + 20 * tb - 3 * tb**2

    scene = [
        dict(id=1, lat=lane_centre(2), lane=2, lon=lin(100, 20)),
        dict(id=2, lat=lane_centre(2), lane=lambda t: np.where(t < 9.0, 2, 3), lon=lin(110, 20)),  # right at +3 s
        dict(id=3, lat=lane_centre(2), lane=lambda t: np.where(t < 9.0, 2, 1), lon=lin(90, 20)),  # left at +3 s
        dict(id=4, lat=lane_centre(2), lane=2, lon=braking),  # hard stop
        dict(id=5, lat=lane_centre(3), lane=3, lon=lin(100, 20)),  # keep, normal
        dict(id=6, lat=lane_centre(1), lane=lambda t: np.where(t < 2.5, 2, 1), lon=lin(104, 20)),  # left 3.5 s ago
    ]
    preprocess(make_tracks(scene), tmp_path / "ds", progress=False)
    a = load(tmp_path / "ds")
    t = targets_of(a, sample_of(a, 1, 30))
    assert set(t) == {2, 3, 4, 5, 6}
    lat = {v: int(a["target_lat"][k]) for v, (_, k) in t.items()}
    lon = {v: int(a["target_lon"][k]) for v, (_, k) in t.items()}
    assert lat == {2: 2, 3: 1, 4: 0, 5: 0, 6: 1}
    assert lon == {2: 0, 3: 0, 4: 1, 5: 0, 6: 0}
    m = read_manifest(tmp_path / "ds")
    all_lat = {k: sum(m["counts"]["lateral"][s][k] for s in fmt.SPLITS) for k in ("keep", "left", "right")}
    assert sum(all_lat.values()) == m["counts"]["targets"]["all"]
    assert all_lat["right"] == int(np.count_nonzero(a["target_lat"] == 2))


# --------------------------------------------------------------------------------------------------------- split


def test_split_rule_on_ids():
    ids = np.arange(1, 11)
    assert prep_mod.split_of(ids, 10).tolist() == [0] * 7 + [1] + [2, 2]
    assert prep_mod.split_of([700, 701, 800, 801], 1000).tolist() == [0, 1, 1, 2]
    # other splits: whole percentages of the id range
    assert prep_mod.split_of(ids, 10, (50, 30, 20)).tolist() == [0] * 5 + [1] * 3 + [2, 2]
    assert prep_mod.split_of(ids, 10, (0, 0, 100)).tolist() == [2] * 10
    for bad in ((70, 10), (70, 10, 10), (70.5, 9.5, 20), (-10, 10, 100), "abc"):
        with pytest.raises(ValueError, match="`split` must be three whole percentages"):
            prep_mod.split_of(ids, 10, bad)
    assert prep_mod.recording_of("highd/01/dir1") == "highd/01"
    assert prep_mod.recording_of("highd/01/dir2") == "highd/01"
    assert prep_mod.recording_of("ngsim/us-101/trajectories-0750am-0805am") == "ngsim/us-101/trajectories-0750am-0805am"
    assert prep_mod.recording_of("ngsim/peachtree/x/p1/sb") == "ngsim/peachtree/x/p1"


def test_split_is_per_recording(tmp_path):
    # two directions of one recording (ids 1..4 and 11..14) and another recording (ids 1..4): max 14 for the
    # first two roads, 4 for the third
    scene = []
    for road, base in ((0, 0), (1, 10), (2, 0)):
        for i, dy in enumerate((0, 10, 20, 30)):
            scene.append(dict(id=base + i + 1, road=road, lat=lane_centre(2), lane=2, lon=lin(100 + dy, 20)))
    names = ("highd/07/dir1", "highd/07/dir2", "highd/08/dir1")
    preprocess(make_tracks(scene, road_names=names), tmp_path / "ds", progress=False)
    a = load(tmp_path / "ds")
    m = read_manifest(tmp_path / "ds")
    ego_vehicle = a["row_vehicle"][a["sample_row"]]
    ego_road = a["row_road"][a["sample_row"]]
    want = np.where(ego_road < 2, prep_mod.split_of(ego_vehicle, 14), prep_mod.split_of(ego_vehicle, 4))
    assert np.array_equal(a["sample_split"], want)
    assert set(a["sample_split"][ego_road == 0]) == {0}  # ids 1..4 <= 0.7 * 14: all train
    assert set(a["sample_split"][ego_road == 1]) == {1, 2}  # 11 <= 0.8 * 14 < 12
    assert [r["recording"] for r in m["roads"]] == ["highd/07", "highd/07", "highd/08"]
    assert [r["max_vehicle_id"] for r in m["roads"]] == [4, 14, 4]
    for split, code in zip(fmt.SPLITS, range(3)):
        assert m["counts"]["samples"][split] == int(np.count_nonzero(a["sample_split"] == code))


# ------------------------------------------------------------------------------ determinism, atomicity, manifest


@pytest.fixture(scope="module")
def highway():
    return highway_tracks(12_000, seed=7)


def _files(path):
    return {p.name: p.read_bytes() for p in sorted(Path(path).glob("*.npy"))}


def test_rerun_is_byte_identical(tmp_path, highway):
    m1 = preprocess(highway, tmp_path / "a", workers=1, progress=False)
    m2 = preprocess(highway, tmp_path / "b", workers=3, progress=False)
    f1, f2 = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert f1.keys() == f2.keys() == {f"{k}.npy" for k in m1["arrays"]}
    assert all(f1[k] == f2[k] for k in f1)
    assert m1["counts"] == m2["counts"] and m1["counts"]["samples"]["all"] > 1000
    # again with --overwrite over the first
    preprocess(highway, tmp_path / "a", overwrite=True, progress=False)
    assert _files(tmp_path / "a") == f1


def test_several_roads_in_parallel_equal_one_by_one(tmp_path, highway):
    other = highway_tracks(6_000, seed=8, name="synthetic/other")
    both = Tracks.concat([highway, other])
    preprocess(both, tmp_path / "both", workers=2, progress=False)
    preprocess(other, tmp_path / "other", workers=1, progress=False)
    a, b = load(tmp_path / "both"), load(tmp_path / "other")
    first = a["row_road"] == 0
    n0 = int(first.sum())
    s0 = int(np.count_nonzero(a["row_road"][a["sample_row"]] == 0))
    assert np.array_equal(a["row_lon"][~first], b["row_lon"])
    assert np.array_equal(a["row_track"][~first] - a["row_track"][~first][0], b["row_track"])
    assert np.array_equal(a["sample_row"][s0:] - n0, b["sample_row"])
    t0 = a["target_offsets"][s0]
    assert np.array_equal(a["target_row"][t0:] - n0, b["target_row"])
    assert np.array_equal(a["target_offsets"][s0:] - t0, b["target_offsets"])
    n_nbr0 = a["nbr_offsets"][n0]
    assert np.array_equal(a["nbr_offsets"][n0:] - n_nbr0, b["nbr_offsets"])
    assert np.array_equal(a["nbr_row"][n_nbr0:] - n0, b["nbr_row"])


def test_failure_leaves_no_output(tmp_path, highway, monkeypatch):
    real = prep_mod._write_concat
    calls = []

    def failing(*args, **kwargs):
        calls.append(1)
        if len(calls) == 9:
            raise RuntimeError("injected failure")
        return real(*args, **kwargs)

    monkeypatch.setattr(prep_mod, "_write_concat", failing)
    with pytest.raises(RuntimeError, match="injected"):
        preprocess(highway, tmp_path / "ds", progress=False)
    assert list(tmp_path.iterdir()) == []
    # a failed overwrite keeps the old dataset
    monkeypatch.setattr(prep_mod, "_write_concat", real)
    preprocess(highway, tmp_path / "ds", grid="pip", progress=False)
    before = _files(tmp_path / "ds")
    calls.clear()
    monkeypatch.setattr(prep_mod, "_write_concat", failing)
    with pytest.raises(RuntimeError, match="injected"):
        preprocess(highway, tmp_path / "ds", overwrite=True, progress=False)
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]
    assert _files(tmp_path / "ds") == before


def test_manifest(tmp_path):
    src = write_ngsim_txt(tmp_path / "raw" / "synthetic.txt", 8_000, seed=2)
    from pip_native.io import read_ngsim

    tracks = read_ngsim(src)
    m = preprocess(tracks, tmp_path / "ds", stride=2, progress=False)
    assert read_manifest(tmp_path / "ds") == json.loads(json.dumps(m))
    assert m["format"] == fmt.FORMAT_NAME and m["format_version"] == fmt.FORMAT_VERSION
    (s,) = m["sources"]
    assert s["name"] == "synthetic.txt" and s["size"] == src.stat().st_size
    assert s["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    p = m["parameters"]
    assert p["stride"] == 2 and p["grid"] == "both" and p["history"] == 15 and p["future"] == 25
    assert p["dt"] == 0.2 and p["max_gap"] == 0.5 and p["pip_grid"]["n_lon"] == 25
    assert m["roads"][0]["name"] == tracks.road_names[0] == "ngsim/synthetic"
    c = m["counts"]
    assert c["rows_in"] == 8_000
    assert sum(c["samples"][k] for k in fmt.SPLITS) == c["samples"]["all"] > 0
    assert sum(c["targets"][k] for k in fmt.SPLITS) == c["targets"]["all"]
    for k in fmt.SPLITS:
        assert sum(c["lateral"][k].values()) == sum(c["longitudinal"][k].values()) == c["targets"][k]
    arrays = fmt.open_arrays(tmp_path / "ds")
    assert set(arrays) == set(fmt.array_names("both"))
    assert arrays["row_lat"].shape == (c["rows"],) and arrays["target_offsets"].shape == (c["samples"]["all"] + 1,)
    assert int(arrays["target_offsets"][-1]) == c["targets"]["all"] == arrays["target_row"].shape[0]
    assert int(arrays["nbr_offsets"][-1]) == arrays["nbr_row"].shape[0] == c["nbrs"]


def test_cpp_and_numpy_pipelines_agree(tmp_path):
    tracks = highway_tracks(6_000, seed=11, lanes=3, road_length=300.0)
    mc = preprocess(tracks, tmp_path / "cpp", backend="cpp", progress=False)
    mn = preprocess(tracks, tmp_path / "numpy", backend="numpy", progress=False)
    assert mc["counts"] == mn["counts"] and mc["counts"]["targets"]["all"] > 100
    fc, fn = _files(tmp_path / "cpp"), _files(tmp_path / "numpy")
    assert fc.keys() == fn.keys()
    for k in fc:
        assert fc[k] == fn[k], k


# ------------------------------------------------------------------------------------------------- bad arguments


def test_bad_arguments(tmp_path, highway):
    with pytest.raises(ValueError, match="grid"):
        preprocess(highway, tmp_path / "x", grid="square")
    with pytest.raises(ValueError, match="stride"):
        preprocess(highway, tmp_path / "x", stride=0)
    with pytest.raises(ValueError, match="backend"):
        preprocess(highway, tmp_path / "x", backend="fortran")
    with pytest.raises(TypeError, match="Tracks"):
        preprocess({"lat": []}, tmp_path / "x")
    with pytest.raises(ValueError, match="no samples"):
        preprocess(highway.take(np.zeros(len(highway), bool)), tmp_path / "x")
    with pytest.raises(ValueError, match="no samples"):  # 4 s tracks
        preprocess(highway.take(highway.time < 4.0), tmp_path / "x")
    with pytest.raises(FileNotFoundError):
        preprocess(highway, tmp_path / "x", sources=[tmp_path / "missing.txt"])
    assert not (tmp_path / "x").exists()
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "precious.txt").write_text("keep me")
    with pytest.raises(FileExistsError):
        preprocess(highway, tmp_path / "x")
    with pytest.raises(FileExistsError, match="not a pip_native dataset"):
        preprocess(highway, tmp_path / "x", overwrite=True)
    assert (tmp_path / "x" / "precious.txt").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"]


# ------------------------------------------------------------------------------------------------------ the CLI


def run_cli(capsys, *argv):
    rc = cli.main(["preprocess", *map(str, argv), "--no-progress"])
    out, err = capsys.readouterr()
    return rc, out, err


def test_cli_ngsim(tmp_path, capsys):
    src = write_ngsim_txt(tmp_path / "us-101" / "trajectories-synthetic.txt", 10_000, seed=4)
    rc, out, err = run_cli(
        capsys, "--source", "ngsim", src, "--out", tmp_path / "ds", "--stride", "2", "--workers", "2"
    )
    assert rc == 0, err
    m = read_manifest(tmp_path / "ds")
    assert f"{m['counts']['samples']['all']} samples" in out
    assert m["roads"][0]["name"] == "ngsim/us-101/trajectories-synthetic"
    assert m["parameters"]["stride"] == 2
    rc, out, err = run_cli(capsys, "--source", "ngsim", src, "--out", tmp_path / "ds")
    assert rc == 2 and "exists" in err and "--overwrite" in err
    rc, out, err = run_cli(capsys, "--source", "ngsim", src, "--out", tmp_path / "ds", "--overwrite", "--grid", "pip")
    assert rc == 0, err
    assert read_manifest(tmp_path / "ds")["parameters"]["grid"] == "pip"
    # a test-only dataset (e.g. a held-out simulation seed)
    rc, out, err = run_cli(capsys, "--source", "ngsim", src, "--out", tmp_path / "test-only", "--split", "0/0/100")
    assert rc == 0, err
    m = read_manifest(tmp_path / "test-only")
    assert m["parameters"]["split"] == {"train": 0, "val": 0, "test": 100}
    assert m["counts"]["samples"]["test"] == m["counts"]["samples"]["all"] > 0
    rc, out, err = run_cli(capsys, "--source", "ngsim", src, "--out", tmp_path / "bad", "--split", "80/30/10")
    assert rc == 2 and "`split` must be three whole percentages" in err


def test_cli_fixtures_are_too_short(tmp_path, capsys):
    # the reader fixtures hold 4 s tracks: read fine, then a clear "no samples" error and no output
    rc, out, err = run_cli(capsys, "--source", "ngsim", DATA / "ngsim_us101_tiny.txt", "--out", tmp_path / "a")
    assert rc == 2 and "no samples" in err
    rc, out, err = run_cli(capsys, "--source", "highd", DATA / "highd", "--out", tmp_path / "b")
    assert rc == 2 and "no samples" in err
    rc, out, err = run_cli(capsys, "--source", "highd", DATA / "highd", "--recordings", "2", "--out", tmp_path / "b")
    assert rc == 2 and "no samples" in err
    assert list(tmp_path.iterdir()) == []


def test_cli_bad_input(tmp_path, capsys):
    rc, out, err = run_cli(capsys, "--source", "ngsim", tmp_path / "nope.txt", "--out", tmp_path / "ds")
    assert rc == 2 and "no such file" in err
    rc, out, err = run_cli(capsys, "--source", "ngsim", DATA / "highd", "--out", tmp_path / "ds")
    assert rc == 2 and "folder" in err and "--source highd" in err
    rc, out, err = run_cli(capsys, "--source", "highd", DATA / "ngsim_us101_tiny.txt", "--out", tmp_path / "ds")
    assert rc == 2 and "cannot read the highd input" in err
    rc, out, err = run_cli(capsys, "--source", "highd", DATA / "highd", "--location", "i-80", "--out", tmp_path / "ds")
    assert rc == 2 and "--location" in err
    with pytest.raises(SystemExit, match="2"):  # a bad number is an argparse error (one line, exit 2)
        run_cli(capsys, "--source", "ngsim", DATA / "ngsim_us101_tiny.txt", "--out", tmp_path / "ds", "--stride", "0")
    assert "argument --stride" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["preprocess", "--source", "argoverse", str(DATA), "--out", str(tmp_path / "ds")])
    capsys.readouterr()
    assert list(tmp_path.iterdir()) == []
