"""Issue #12, class 6 (bad data is refused, not silently used) and the malformed-manifest case of class 7.

Raw files: truncated lines, missing and extra columns, non-numeric cells, a UTF-8 BOM, the same input given twice,
huge and negative ids, lane ids beyond int32, impossible positions and sizes (errors), implausible speeds (a
warning with counts). The split: exact for ids near 1e17 and near the int64 maximum, negative ids refused. A
dataset directory: every array corrupted in turn and every manifest field broken gives a clear ValueError when the
directory is opened, never an IndexError, KeyError, AttributeError or TypeError later.
"""

import gzip
import json
import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pip_native.data import PiPDataset, preprocess
from pip_native.data import format as fmt
from pip_native.data import preprocessing as prep_mod
from pip_native.data.format import DatasetError
from pip_native.data.synthetic import highway_tracks
from pip_native.io import DataWarning, FormatError, Tracks, read_highd, read_ngsim
from pip_native.io.ngsim import TXT_COLUMNS

DATA = Path(__file__).resolve().parents[1] / "data"
NGSIM_TXT = DATA / "ngsim_us101_tiny.txt"
HIGHD = DATA / "highd"
I64 = np.iinfo(np.int64).max
BOM = b"\xef\xbb\xbf"


PEACHTREE = DATA / "ngsim_peachtree_sample.csv"  # the real NGSIM portal sample the repository carries


def _same(a: Tracks, b: Tracks):
    """The same rows (road names may differ: they carry the file names)."""
    assert len(a.road_names) == len(b.road_names) and len(a) == len(b)
    for k, v in a.columns.items():
        assert np.array_equal(v, b.columns[k]), k


def _raises(exc, parts, fn, *args, **kwargs):
    with pytest.raises(exc) as e:
        fn(*args, **kwargs)
    msg = str(e.value)
    for part in parts:
        assert part in msg, f"{part!r} not in {msg!r}"
    return e.value


# ------------------------------------------------------------------------------------------------ raw files: NGSIM


def _txt(tmp: Path, edit) -> Path:
    """The NGSIM fixture with ``edit(lines) -> lines`` applied (each line a list of its 18 fields)."""
    lines = [line.split() for line in NGSIM_TXT.read_text().splitlines()]
    p = tmp / "t.txt"
    p.write_text("".join(" ".join(f) + "\n" for f in edit(lines)))
    return p


def _set(row: int, column: str, value: str):
    def edit(lines):
        lines[row][TXT_COLUMNS.index(column)] = value
        return lines

    return edit


def _set_column(column: str, fn):
    def edit(lines):
        i = TXT_COLUMNS.index(column)
        for f in lines:
            f[i] = fn(f[i])
        return lines

    return edit


NGSIM_ERRORS = {
    # truncated, cut in the middle of a line (a field cut short, and the fields after it gone)
    "cut-mid-line": (lambda tmp: _cut(tmp, NGSIM_TXT.read_text(), 0.5), ["t.txt", "fields", "truncated"]),
    "wrong-column-count": (
        lambda tmp: _txt(tmp, lambda ls: ls[:5] + [ls[5] + ["7"]] + ls[6:]),
        ["t.txt", "line 6", "has 19 fields", "18"],
    ),
    "non-numeric": (lambda tmp: _txt(tmp, _set(3, "v_Vel", "fast")), ["line 4", "'v_Vel'", "'fast' is not a number"]),
    "negative-id": (
        lambda tmp: _txt(
            tmp, lambda ls: [[("-11" if i == 0 and f[0] == "11" else x) for i, x in enumerate(f)] for f in ls]
        ),
        ["line 1", "'Vehicle_ID'", "vehicle -11", "negative"],
    ),
    "id-beyond-int64": (
        lambda tmp: _txt(tmp, _set(2, "Vehicle_ID", "99999999999999999999")),
        ["line 3", "'Vehicle_ID'", "too large to be read exactly"],
    ),
    "id-beyond-uint64-range": (
        lambda tmp: _txt(tmp, _set(2, "Vehicle_ID", "18446744073709551615")),
        ["line 3", "'Vehicle_ID'", "outside the range of 64-bit integers"],
    ),
    "id-inexact-float": (
        lambda tmp: _txt(tmp, lambda ls: _set(2, "Vehicle_ID", "90071992547409930")(_set(4, "Vehicle_ID", "11.0")(ls))),
        ["line 3", "'Vehicle_ID'", "too large to be read exactly"],
    ),
    "lane-beyond-int32": (
        lambda tmp: _txt(tmp, _set(7, "Lane_ID", "3000000000")),
        ["line 8", "'Lane_ID'", "3000000000", "32-bit"],
    ),
    "position": (lambda tmp: _txt(tmp, _set(5, "Local_X", "5e7")), ["line 6", "'Local_X'", "within 1e+06 m"]),
    "position-y": (
        lambda tmp: _txt(tmp, _set_column("Local_Y", lambda v: str(float(v) + 4e6))),
        ["line 1", "'Local_Y'", "within 1e+06 m"],
    ),
    "length-absurd": (lambda tmp: _txt(tmp, _set(9, "v_Length", "500")), ["line 10", "'v_Length'", "(0, 100] m"]),
    "width-absurd": (lambda tmp: _txt(tmp, _set(9, "v_Width", "90")), ["line 10", "'v_Width'", "(0, 20] m"]),
    "width-zero": (lambda tmp: _txt(tmp, _set(9, "v_Width", "0")), ["line 10", "v_Width 0.0 is not a positive"]),
    "time-absurd": (
        lambda tmp: _txt(tmp, _set_column("Frame_ID", lambda v: str(int(v) + 10**11))),
        ["'Frame_ID'", "further than 1e+09 s"],
    ),
}


def _cut(tmp: Path, text: str, where: float, name="t.txt") -> Path:
    """The text cut at ``where`` (a fraction of its length), in the middle of a line."""
    n = int(len(text) * where)
    while text[n - 1] in "\n ":
        n += 1
    p = tmp / name
    p.write_text(text[:n])
    return p


@pytest.mark.parametrize("case", list(NGSIM_ERRORS))
def test_ngsim_bad_values_are_errors(tmp_path, case):
    make, parts = NGSIM_ERRORS[case]
    path = make(tmp_path)
    e = _raises(FormatError, [str(path)] + parts, read_ngsim, path)
    assert isinstance(e, ValueError)


def test_portal_csv_bad_input(tmp_path):
    df = pd.read_csv(PEACHTREE, dtype=str, keep_default_na=False)
    p = tmp_path / "p.csv"
    df.drop(columns="v_Vel").to_csv(p, index=False)
    _raises(FormatError, ["p.csv", "line 1", "missing column v_Vel"], read_ngsim, p)
    _cut(tmp_path, PEACHTREE.read_text(), 0.6, "p.csv")
    _raises(FormatError, ["p.csv", "truncated"], read_ngsim, p)
    df.to_csv(p, index=False)
    _lines(p, 5, lambda line: line.replace("peachtree", "12,peachtree"))  # a decimal comma: one field too many
    _raises(FormatError, ["p.csv", "line 6", "26 fields", "25"], read_ngsim, p)
    bad = df.copy()
    bad.loc[4, "Local_X"] = "12.5.1"
    bad.to_csv(p, index=False)
    _raises(FormatError, ["p.csv", "line 6", "'Local_X'", "'12.5.1' is not a number"], read_ngsim, p)
    bad = df.copy()
    bad.loc[4, "Lane_ID"] = str(2**31)
    bad.to_csv(p, index=False)
    _raises(FormatError, ["p.csv", "line 6", "'Lane_ID'", "32-bit"], read_ngsim, p)


def test_ngsim_speed_and_jumps_warn_with_counts(tmp_path):
    path = _txt(tmp_path, lambda ls: _set(4, "v_Vel", "400")(_set(6, "v_Vel", "-500")(ls)))
    with pytest.warns(DataWarning) as w:
        t = read_ngsim(path)
    msgs = [str(x.message) for x in w if issubclass(x.category, DataWarning)]
    assert len(msgs) == 1
    assert all(p in msgs[0] for p in (str(path), "'v_Vel'", "2 rows", "line 5", "vehicle 11", "over 100 m/s"))
    assert t.speed.max() == pytest.approx(400 * 0.3048)  # used as given
    # a jump of 1000 ft in 0.1 s in the middle of a track: two steps over 100 m/s
    path = _txt(tmp_path, _set(10, "Local_Y", "1100"))
    with pytest.warns(
        DataWarning,
        match=r"column 'Local_X, Local_Y': 2 rows .* line 11, vehicle 11: the vehicle "
        r"moves .* m/s, over 100 m/s",
    ):
        read_ngsim(path)


def test_last_number_cut_warns(tmp_path):
    # cut inside the last field of the last line: every field is still there and reads as a number
    p = tmp_path / "t.txt"
    p.write_text(NGSIM_TXT.read_text().rstrip("\n")[:-1])
    with pytest.warns(DataWarning, match=r"t.txt, line 228: the file does not end with a line break"):
        assert len(read_ngsim(p)) == len(read_ngsim(NGSIM_TXT))
    folder = _copy(tmp_path)
    f = folder / "01_tracksMeta.csv"  # its last column (numLaneChanges) may be empty: a cut there reads as NaN
    f.write_text(f.read_text().rstrip("\n")[:-1])
    with pytest.warns(DataWarning, match=r"01_tracksMeta.csv, line 7: the file does not end with a line break"):
        read_highd(folder)


def test_clean_inputs_give_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataWarning)
        read_ngsim(NGSIM_TXT)
        read_ngsim(PEACHTREE)
        read_highd(HIGHD)


def test_ngsim_huge_ids_are_read_exactly(tmp_path):
    path = _txt(tmp_path, _set_column("Vehicle_ID", lambda v: str(int(v) + 10**17)))
    t = read_ngsim(path)
    assert np.array_equal(t.vehicle, read_ngsim(NGSIM_TXT).vehicle + 10**17)


# ----------------------------------------------------------------------------------------- raw files: highD


def _highd(tmp: Path, name: str, edit) -> Path:
    folder = tmp / "highd"
    if not folder.exists():
        shutil.copytree(HIGHD, folder)
    df = pd.read_csv(folder / name, dtype=str, keep_default_na=False)
    edit(df).to_csv(folder / name, index=False)
    return folder


def _cell(row, column, value):
    def edit(df):
        df.loc[row, column] = value
        return df

    return edit


HIGHD_ERRORS = {
    "cut-mid-line": (
        lambda tmp: _cut(_copy(tmp), (HIGHD / "01_tracks.csv").read_text(), 0.5, "01_tracks.csv").parent,
        ["01_tracks.csv", "truncated"],
    ),
    "missing-column": (
        lambda tmp: _highd(tmp, "01_tracks.csv", lambda df: df.drop(columns="xVelocity")),
        ["01_tracks.csv", "missing column xVelocity"],
    ),
    "wrong-column-count": (
        lambda tmp: _lines(_copy(tmp) / "01_tracks.csv", 4, lambda line: line + ",7"),
        ["01_tracks.csv", "line 5", "26 fields", "25"],
    ),
    "non-numeric": (
        lambda tmp: _highd(tmp, "01_tracks.csv", _cell(3, "y", "north")),
        ["01_tracks.csv", "line 5", "'north' is not a number"],
    ),
    "negative-id": (
        lambda tmp: _highd(_highd(tmp, "01_tracksMeta.csv", _negate_ids).parent, "01_tracks.csv", _negate_ids),
        ["01_tracks.csv", "'id'", "negative"],
    ),
    "position": (
        lambda tmp: _highd(tmp, "01_tracks.csv", lambda df: df.assign(x=(df["x"].astype(float) * 1e5).astype(str))),
        ["01_tracks.csv", "'x'", "within 1e+06 m"],
    ),
    "length-absurd": (
        lambda tmp: _highd(tmp, "01_tracks.csv", _cell(0, "width", "450")),
        ["01_tracks.csv", "line 2", "'width'", "(0, 100] m"],
    ),
    "width-absurd": (
        lambda tmp: _highd(tmp, "01_tracks.csv", _cell(0, "height", "45")),
        ["01_tracks.csv", "line 2", "'height'", "(0, 20] m"],
    ),
}


def _copy(tmp: Path) -> Path:
    """A copy of the highD fixture folder."""
    folder = tmp / "highd"
    shutil.copytree(HIGHD, folder)
    return folder


def _lines(path: Path, i: int, fn) -> Path:
    """The file with line ``i`` (0-based) replaced by fn(line); returns its folder."""
    lines = path.read_text().splitlines()
    lines[i] = fn(lines[i])
    path.write_text("\n".join(lines) + "\n")
    return path.parent


def _negate_ids(df):
    return df.assign(id="-" + df["id"])


@pytest.mark.parametrize("case", list(HIGHD_ERRORS))
def test_highd_bad_values_are_errors(tmp_path, case):
    make, parts = HIGHD_ERRORS[case]
    _raises(FormatError, parts, read_highd, make(tmp_path))


def test_highd_speed_warns(tmp_path):
    folder = _highd(tmp_path, "01_tracks.csv", _cell(5, "xVelocity", "-150.0"))
    with pytest.warns(
        DataWarning,
        match=r"01_tracks.csv, column 'xVelocity, yVelocity': 1 row .* line 7, "
        r"vehicle 1: speed 150 m/s is over 100 m/s",
    ):
        read_highd(folder)


# ------------------------------------------------------------------------------------------------------------ BOM


def test_bom_ngsim_txt(tmp_path):
    want = read_ngsim(NGSIM_TXT, location="us-101")
    p = tmp_path / "t.txt"
    p.write_bytes(BOM + NGSIM_TXT.read_bytes())
    _same(read_ngsim(p, location="us-101"), want)
    g = tmp_path / "t.txt.gz"
    g.write_bytes(gzip.compress(BOM + NGSIM_TXT.read_bytes()))
    _same(read_ngsim(g, location="us-101"), want)


def test_bom_portal_csv(tmp_path):
    p = tmp_path / "p.csv"
    p.write_bytes(BOM + PEACHTREE.read_bytes())
    want = read_ngsim(PEACHTREE)
    got = read_ngsim(p)
    assert got.road_names == tuple(n.replace("ngsim_peachtree_sample", "p") for n in want.road_names)
    for k, v in want.columns.items():
        assert np.array_equal(v, got.columns[k]), k


def test_bom_highd(tmp_path):
    folder = tmp_path / "highd"
    shutil.copytree(HIGHD, folder)
    for f in folder.iterdir():
        f.write_bytes(BOM + f.read_bytes())
    _same(read_highd(folder), read_highd(HIGHD))


# ------------------------------------------------------------------------------------------------ duplicate inputs


def test_same_ngsim_file_twice(tmp_path):
    _raises(FormatError, [str(NGSIM_TXT), "given twice"], read_ngsim, [NGSIM_TXT, NGSIM_TXT])
    other = tmp_path / "sub" / ".." / NGSIM_TXT.name
    (tmp_path / "sub").mkdir()
    shutil.copy(NGSIM_TXT, tmp_path / NGSIM_TXT.name)
    _raises(FormatError, ["given twice"], read_ngsim, [tmp_path / NGSIM_TXT.name, other])
    copy = tmp_path / "trajectories-0820am-0835am.txt"
    shutil.copy(NGSIM_TXT, copy)
    _raises(FormatError, [str(copy), "same content as", str(NGSIM_TXT), "sha256"], read_ngsim, [NGSIM_TXT, copy])
    copy.write_bytes(b"\t" + NGSIM_TXT.read_bytes()[1:])  # same size, other bytes (the same data): read
    assert len(read_ngsim([NGSIM_TXT, copy])) == 2 * len(read_ngsim(NGSIM_TXT))


def test_same_highd_files_twice(tmp_path):
    _raises(FormatError, ["given twice"], read_highd, [HIGHD, HIGHD])
    _raises(FormatError, ["01_tracks.csv", "given twice"], read_highd, [HIGHD, HIGHD / "01_tracks.csv"])
    folder = tmp_path / "highd"
    shutil.copytree(HIGHD, folder)
    for kind in ("tracks", "tracksMeta", "recordingMeta"):
        shutil.copy(folder / f"01_{kind}.csv", folder / f"03_{kind}.csv")
    _raises(FormatError, ["03_", "same content as", "01_"], read_highd, folder)
    assert len(read_highd(folder, recordings=[1, 2])) == len(read_highd(HIGHD))


def test_preprocess_refuses_duplicate_sources(tmp_path):
    t = read_ngsim(NGSIM_TXT)
    _raises(FormatError, ["given twice"], preprocess, Tracks.concat([t, t]), tmp_path / "ds", progress=False)
    copy = tmp_path / "copy.txt"
    shutil.copy(NGSIM_TXT, copy)
    _raises(FormatError, ["same content"], preprocess, t, tmp_path / "ds", sources=[NGSIM_TXT, copy], progress=False)
    assert not (tmp_path / "ds").exists()


def test_cli_duplicate_inputs_one_line(tmp_path, capsys):
    from pip_native.cli import main

    code = main(
        [
            "preprocess",
            "--source",
            "ngsim",
            str(NGSIM_TXT),
            str(NGSIM_TXT),
            "--out",
            str(tmp_path / "o"),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and "given twice" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------------------------------------------- the split


def test_split_exact_for_huge_ids():
    ids = np.arange(1, 101, dtype=np.int64)
    want = prep_mod.split_of(ids, 100)
    assert want.tolist() == [0] * 70 + [1] * 10 + [2] * 20
    for scale in (10**15, 10**16, 9 * 10**16):  # 100 x id overflowed int64 from 9.2e16 on
        assert np.array_equal(prep_mod.split_of(ids * scale, 100 * scale), want), scale
    # near the int64 maximum: floor(70% of max) and floor(80% of max) exactly
    t70, t80 = 7 * I64 // 10, 8 * I64 // 10
    ids = np.array([0, t70, t70 + 1, t80, t80 + 1, I64 - 1, I64], dtype=np.int64)
    assert prep_mod.split_of(ids, I64).tolist() == [0, 0, 1, 1, 2, 2, 2]
    assert prep_mod.split_of(ids, I64, (50, 25, 25)).tolist() == [0, 1, 1, 2, 2, 2, 2]
    assert prep_mod.split_of(ids, I64, (0, 0, 100)).tolist() == [2] * 7  # a 0 % share takes not even id 0
    assert prep_mod.split_of(ids, I64, (0, 80, 20)).tolist() == [1, 1, 1, 1, 2, 2, 2]
    # against Python integers, for random ids and maxima over the whole range
    rng = np.random.default_rng(12)
    m = rng.integers(0, I64, size=2000, dtype=np.int64, endpoint=True)
    v = (rng.random(2000) * m).astype(np.int64)
    got = prep_mod.split_of(v, m)
    want = [0 if 100 * int(a) <= 70 * int(b) else 1 if 100 * int(a) <= 80 * int(b) else 2 for a, b in zip(v, m)]
    assert got.tolist() == want


def test_split_single_and_zero_ids():
    assert prep_mod.split_of([7], 7).tolist() == [2]  # a recording of one vehicle: 7 > 0.8 x 7
    assert prep_mod.split_of([0], 0).tolist() == [0]
    assert prep_mod.split_of([], 5).tolist() == []


@pytest.mark.parametrize(
    "ids, max_id, part",
    [
        ([-1, 3], 3, "vehicle id -1 is negative"),
        ([1, 2], -2, "max_id -2 is negative"),
        ([2**63], 2**63, "outside the range of 64-bit integers"),
        (np.array([2**63], dtype=np.uint64), 5, "outside the range of 64-bit integers"),
        ([1.5, 2.0], 2, "whole numbers"),
        ([True], 1, "whole numbers"),
    ],
)
def test_split_refuses(ids, max_id, part):
    _raises(ValueError, [part], prep_mod.split_of, ids, max_id)


def _table(**change) -> Tracks:
    t = highway_tracks(12_000, seed=5)
    cols = {k: v.copy() for k, v in t.columns.items()}
    for k, fn in change.items():
        cols[k] = fn(cols[k])
    return Tracks(**cols, road_names=t.road_names)


def test_preprocess_huge_ids_split_as_small_ones(tmp_path):
    t = _table()
    preprocess(_table(vehicle=lambda v: (v + 1) * 10**16), tmp_path / "huge", progress=False, grid="pip")
    huge = np.load(tmp_path / "huge" / "sample_split.npy")
    ego = np.load(tmp_path / "huge" / "row_vehicle.npy")[np.load(tmp_path / "huge" / "sample_row.npy")]
    assert (ego % 10**16 == 0).all() and ego.max() > 10**17
    # ids (v + 1) x 1e16 against the max (max + 1) x 1e16 split as the ids v + 1 against max + 1 (before the fix,
    # 100 x id wrapped and every sample went to train)
    assert np.array_equal(huge, prep_mod.split_of(ego // 10**16, int(t.vehicle.max()) + 1))
    assert {0, 1} <= set(np.unique(huge).tolist())


@pytest.mark.parametrize(
    "change, parts",
    [
        (dict(vehicle=lambda v: v - 5), ["road 'synthetic/highway'", "recording", "negative"]),
        (dict(lane=lambda v: v + 2**31), ["lane id", "32-bit"]),
        (dict(cls=lambda v: v + 300), ["class code", "8-bit"]),
        (dict(lat=lambda v: v + 2e6), ["lat", "within 1e+06 m"]),
        (dict(lon=lambda v: v * 1e6), ["lon", "within 1e+06 m"]),
        (dict(length=lambda v: v * 100), ["length", "(0, 100] m"]),
        (dict(width=lambda v: v * 0), ["width", "(0, 20] m"]),
        (dict(speed=lambda v: v * 1e38), ["speed", "float32"]),
    ],
)
def test_preprocess_refuses_impossible_values(tmp_path, change, parts):
    _raises(ValueError, ["tracks table"] + parts, preprocess, _table(**change), tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds").exists()


# ------------------------------------------------------------------------------------------- the dataset directory


@pytest.fixture(scope="module")
def good_ds(tmp_path_factory):
    out = tmp_path_factory.mktemp("good") / "ds"
    preprocess(highway_tracks(12_000, seed=5), out, progress=False)
    return out


def _clone(src: Path, dst: Path) -> Path:
    """A copy of the dataset whose .npy files are links to the good one's (replace one to corrupt it)."""
    dst.mkdir()
    for f in src.iterdir():
        if f.suffix == ".npy":
            os.symlink(f, dst / f.name)
        else:
            shutil.copy(f, dst / f.name)
    return dst


def _rewrite(ds: Path, name: str, fn):
    a = np.load(ds / f"{name}.npy").copy()
    (ds / f"{name}.npy").unlink()
    np.save(ds / f"{name}.npy", fn(a))


def _manifest(ds: Path, fn):
    m = json.loads((ds / "manifest.json").read_text())
    m = fn(m)
    (ds / "manifest.json").write_text(m if isinstance(m, str) else json.dumps(m))


def _open_fails(ds: Path, parts):
    e = _raises(DatasetError, parts, PiPDataset, ds, split="all")
    assert isinstance(e, ValueError)
    return e


def test_good_dataset_opens(good_ds):
    ds = PiPDataset(good_ds, split="all")
    assert len(ds) > 0
    ds.collate(list(range(min(len(ds), 64))))
    with pytest.raises(IndexError, match="sample numbers"):
        ds.collate([len(ds)])


ALL_ARRAYS = list(fmt.array_names("both"))


@pytest.mark.parametrize("name", ALL_ARRAYS)
@pytest.mark.parametrize("kind", ["shorter", "longer", "dtype", "truncated", "not-npy", "missing", "2d", "big-endian"])
def test_every_array_damaged(good_ds, tmp_path, name, kind):
    ds = _clone(good_ds, tmp_path / "ds")
    f = ds / f"{name}.npy"
    if kind == "shorter":
        _rewrite(ds, name, lambda a: a[:-1])
        parts = [f.name, "the manifest says"]
    elif kind == "longer":
        _rewrite(ds, name, lambda a: np.concatenate([a, a[-1:]]))
        parts = [f.name, "the manifest says"]
    elif kind == "dtype":
        _rewrite(ds, name, lambda a: a.astype(np.float64 if a.dtype != np.float64 else np.float32))
        parts = [f.name, "the manifest says"]
    elif kind == "2d":
        _rewrite(ds, name, lambda a: a[:, None])
        parts = [f.name, "the manifest says"]
    elif kind == "big-endian":
        _rewrite(ds, name, lambda a: a.astype(a.dtype.newbyteorder(">")) if a.dtype.itemsize > 1 else a[:-1])
        parts = [f.name, "the manifest says"]
    elif kind == "truncated":
        data = f.read_bytes()
        f.unlink()
        f.write_bytes(data[: len(data) - 5])
        parts = [f.name, "truncated"]
    elif kind == "not-npy":
        f.unlink()
        f.write_bytes(b"PK\x03\x04 not an array at all" * 3)
        parts = [f.name, "not a readable .npy array"]
    else:
        f.unlink()
        parts = [f.name, "is missing"]
    _open_fails(ds, parts)


def _set_entry(i, value):
    def fn(a):
        a[i] = value
        return a

    return fn


def _swap_inner(a):
    """Offsets made to decrease in the middle (first and last kept)."""
    j = len(a) // 2
    assert a[j - 1] > 0
    a[j] = a[j - 1] - 1
    return a


CONTENT = {
    "row_road": (_set_entry(3, 7), ["row_road.npy", "entry 3", "road indices"]),
    "row_track": (_set_entry(-1, 0), ["row_track.npy", "increase with the row"]),
    "row_before-negative": (_set_entry(5, -1), ["row_before.npy", "entry 5", "is -1"]),
    "row_before-start": (_set_entry(0, 1), ["row_before.npy", "entry 0", "before the first row"]),
    "row_after-end": (_set_entry(-1, 1), ["row_after.npy", "after the last row"]),
    "row_lat-nan": (_set_entry(10, np.nan), ["row_lat.npy", "entry 10", "finite"]),
    "row_lon-inf": (_set_entry(11, np.inf), ["row_lon.npy", "entry 11", "finite"]),
    "sample_row-out": (_set_entry(2, 10**9), ["sample_row.npy", "entry 2", "rows of the"]),
    "sample_row-negative": (_set_entry(2, -1), ["sample_row.npy", "entry 2", "is -1"]),
    "sample_row-short-history": (_set_entry(0, 0), ["sample_row.npy", "entry 0", "steps of history"]),
    "sample_split": (_set_entry(4, 3), ["sample_split.npy", "entry 4", "split codes"]),
    "target_offsets-first": (_set_entry(0, 1), ["target_offsets.npy", "entry 0", "run from 0"]),
    "target_offsets-last": (_set_entry(-1, 10**9), ["target_offsets.npy", "run from 0 to the"]),
    "target_offsets-decrease": (_swap_inner, ["target_offsets.npy", "offsets never decrease"]),
    "target_row-out": (_set_entry(1, 10**9), ["target_row.npy", "entry 1", "rows of the"]),
    "target_row-short-history": (_set_entry(1, 0), ["target_row.npy", "entry 1", "steps of history"]),
    "target_cell": (_set_entry(6, 125), ["target_cell.npy", "entry 6", "25 x 5 PiP"]),
    "target_cell-negative": (_set_entry(6, -3), ["target_cell.npy", "entry 6", "is -3"]),
    "target_lat": (_set_entry(6, 3), ["target_lat.npy", "entry 6", "lateral maneuver"]),
    "target_lon": (_set_entry(6, 2), ["target_lon.npy", "entry 6", "longitudinal maneuver"]),
    "nbr_offsets-last": (_set_entry(-1, 5), ["nbr_offsets.npy", "run from 0 to the"]),
    "nbr_offsets-decrease": (_swap_inner, ["nbr_offsets.npy", "offsets never decrease"]),
    "nbr_row": (_set_entry(9, 10**12), ["nbr_row.npy", "entry 9", "rows of the"]),
    "nbr_cell": (_set_entry(9, 200), ["nbr_cell.npy", "entry 9", "25 x 5 PiP"]),
    "lane_nbr_offsets-first": (_set_entry(0, -1), ["lane_nbr_offsets.npy", "entry 0", "run from 0"]),
    "lane_nbr_offsets-decrease": (_swap_inner, ["lane_nbr_offsets.npy", "offsets never decrease"]),
    "lane_nbr_row": (_set_entry(9, -7), ["lane_nbr_row.npy", "entry 9", "is -7"]),
    "lane_nbr_cell": (_set_entry(9, 39), ["lane_nbr_cell.npy", "entry 9", "13 x 3 lane"]),
}


@pytest.mark.parametrize("case", list(CONTENT))
def test_array_contents_out_of_bounds(good_ds, tmp_path, case):
    ds = _clone(good_ds, tmp_path / "ds")
    fn, parts = CONTENT[case]
    name = next(n for n in sorted(ALL_ARRAYS, key=len, reverse=True) if case.startswith(n))
    _rewrite(ds, name, fn)
    _open_fails(ds, parts)


def _drop(*keys):
    def fn(m):
        obj = m
        for k in keys[:-1]:
            obj = obj[k]
        del obj[keys[-1]]
        return m

    return fn


def _put(value, *keys):
    def fn(m):
        obj = m
        for k in keys[:-1]:
            obj = obj[k]
        obj[keys[-1]] = value
        return m

    return fn


MANIFEST = {
    "not-json": (lambda m: '{"format": ', ["manifest.json", "cannot be read as JSON"]),
    "binary": (lambda m: "\udcff", ["manifest.json"]),
    "deep": (lambda m: "[" * 100_000 + "]" * 100_000, ["manifest.json"]),
    "list": (lambda m: [m], ["manifest.json", "JSON list, not an object"]),
    "null": (lambda m: None, ["manifest.json", "JSON NoneType"]),
    "no-format": (_drop("format"), ["manifest.json", "not a pip_native dataset manifest"]),
    "format-version-missing": (_drop("format_version"), ["format version null"]),
    "format-version-string": (_put("1", "format_version"), ['format version "1"']),
    "format-version-bool": (_put(True, "format_version"), ["format version true"]),
    "no-parameters": (_drop("parameters"), ["manifest.json", "'parameters' is missing"]),
    "parameters-list": (_put([], "parameters"), ["'parameters' must be an object; it is list"]),
    "no-grid": (_drop("parameters", "grid"), ["'parameters.grid' is missing"]),
    "grid-unknown": (_put("hex", "parameters", "grid"), ["'parameters.grid' must be one of"]),
    "grid-number": (_put(3, "parameters", "grid"), ["'parameters.grid' must be a string"]),
    "grid-disagrees": (
        _put("pip", "parameters", "grid"),
        ["'arrays' lists \"lane_nbr_offsets\"", "not arrays of a grid 'pip' dataset"],
    ),
    "no-arrays": (_drop("arrays"), ["'arrays' is missing"]),
    "arrays-list": (_put([1], "arrays"), ["'arrays' must be an object"]),
    "array-missing": (_drop("arrays", "nbr_cell"), ["'arrays' lacks nbr_cell"]),
    "array-unknown": (
        _put({"dtype": "int64", "shape": [1]}, "arrays", "../../etc/passwd"),
        ["'arrays' lists \"../../etc/passwd\""],
    ),
    "array-spec-string": (_put("int64", "arrays", "row_road"), ["'arrays.row_road' must be an object"]),
    "dtype-missing": (_drop("arrays", "target_row", "dtype"), ["'arrays.target_row.dtype' is missing"]),
    "dtype-wrong": (_put("float64", "arrays", "target_row", "dtype"), ["'arrays.target_row.dtype' is 'float64'"]),
    "dtype-number": (_put(8, "arrays", "target_row", "dtype"), ["'arrays.target_row.dtype' must be a string"]),
    "shape-missing": (_drop("arrays", "row_lat", "shape"), ["'arrays.row_lat.shape' is missing"]),
    "shape-string": (_put("12", "arrays", "row_lat", "shape"), ["'arrays.row_lat.shape' must be a list"]),
    "shape-negative": (_put([-1], "arrays", "row_lat", "shape"), ["'arrays.row_lat.shape' must be [length]"]),
    "shape-float": (_put([1.5], "arrays", "row_lat", "shape"), ["'arrays.row_lat.shape' must be [length]"]),
    "shape-bool": (_put([True], "arrays", "row_lat", "shape"), ["'arrays.row_lat.shape' must be [length]"]),
    "shape-2d": (_put([3, 4], "arrays", "row_lat", "shape"), ["'arrays.row_lat.shape' must be [length]"]),
    "shape-huge": (_put([10**30], "arrays", "row_lat", "shape"), ["'arrays.row_lat.shape'"]),
    "no-roads": (_drop("roads"), ["'roads' is missing"]),
    "roads-dict": (_put({}, "roads"), ["'roads' must be a list"]),
    "road-not-object": (_put([3], "roads"), ["'roads[0]' must be an object"]),
    "road-name-missing": (lambda m: _drop("roads", 0, "name")(m), ["'roads[0].name' is missing"]),
    "road-name-number": (_put(5, "roads", 0, "name"), ["'roads[0].name' must be a string"]),
    "no-counts": (_drop("counts"), ["'counts' is missing"]),
    "counts-samples-missing": (_drop("counts", "samples"), ["'counts.samples' is missing"]),
    "count-string": (_put("5", "counts", "samples", "train"), ["'counts.samples.train' must be an integer"]),
    "count-negative": (_put(-1, "counts", "targets", "val"), ["'counts.targets.val' is negative"]),
    "count-sum": (
        lambda m: _put(m["counts"]["samples"]["train"] + 1, "counts", "samples", "train")(m),
        ["'counts.samples'", "differs from all"],
    ),
    "count-wrong": (
        lambda m: _put(m["counts"]["samples"]["test"] + 1, "counts", "samples", "test")(
            _put(m["counts"]["samples"]["train"] - 1, "counts", "samples", "train")(m)
        ),
        ["'counts.samples.train'", "sample_split.npy"],
    ),
    "count-all": (
        lambda m: _put(m["counts"]["targets"]["all"] + 1, "counts", "targets", "all")(
            _put(m["counts"]["targets"]["test"] + 1, "counts", "targets", "test")(m)
        ),
        ["'counts.targets.all'", "the arrays hold"],
    ),
    "lengths-disagree": (
        lambda m: _put([m["arrays"]["row_road"]["shape"][0] + 1], "arrays", "row_speed", "shape")(m),
        ["'arrays.row_speed.shape'", "it must be"],
    ),
}


@pytest.mark.parametrize("case", list(MANIFEST))
def test_malformed_manifest(good_ds, tmp_path, case):
    ds = _clone(good_ds, tmp_path / "ds")
    fn, parts = MANIFEST[case]
    if case == "binary":
        (ds / "manifest.json").write_bytes(b"\xff\xfe{")
    else:
        _manifest(ds, fn)
    _open_fails(ds, parts)
    with pytest.raises(DatasetError):
        fmt.open_arrays(ds)


def test_huge_manifest_refused_before_parsing(good_ds, tmp_path, monkeypatch):
    ds = _clone(good_ds, tmp_path / "ds")
    monkeypatch.setattr(fmt, "MAX_MANIFEST_BYTES", 100)
    _open_fails(ds, ["manifest.json", "bytes; a dataset manifest is at most 100"])


def test_worker_copy_reopens_without_revalidating(good_ds, monkeypatch):
    import pickle

    ds = PiPDataset(good_ds, split="train")
    calls = []
    monkeypatch.setattr(fmt, "validate_arrays", lambda *a: calls.append(a))
    again = pickle.loads(pickle.dumps(ds))
    assert calls == [] and len(again) == len(ds)
