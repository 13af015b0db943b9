"""The raw-data readers: NGSIM (.txt and the portal CSV export) and highD, against the formats' conventions, the
fixtures of tests/data (regenerate with tests/data/make_fixtures.py) and the real Peachtree sample (also in
tests/data, see its README)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pip_native.io import FormatError, Tracks, read_highd, read_ngsim
from pip_native.io.ngsim import CSV_COLUMNS, TXT_COLUMNS

DATA = Path(__file__).resolve().parent / "data"
NGSIM_TXT = DATA / "ngsim_us101_tiny.txt"
HIGHD = DATA / "highd"
FT = 0.3048


#: the real NGSIM Peachtree sample, carried by the repository (provenance and sha256: tests/data/README.md)
PEACHTREE = DATA / "ngsim_peachtree_sample.csv"


@pytest.fixture(scope="module")
def peachtree_path() -> Path:
    return PEACHTREE


@pytest.fixture(scope="module")
def peachtree(peachtree_path) -> Tracks:
    return read_ngsim(peachtree_path)


def _raw_txt(path=NGSIM_TXT) -> pd.DataFrame:
    return pd.read_csv(path, sep=r"\s+", header=None, names=TXT_COLUMNS)


def _rows(tracks: Tracks, road: str, vehicle: int) -> pd.DataFrame:
    df = tracks.to_pandas()
    return df[(df["road"] == road) & (df["vehicle"] == vehicle)].reset_index(drop=True)


def assert_sorted(t: Tracks):
    order = np.lexsort((t.time, t.vehicle, t.road))
    assert np.array_equal(order, np.arange(len(t)))


# ----------------------------------------------------------------------------------------------- NGSIM .txt


def test_ngsim_txt_units_and_centre():
    t = read_ngsim(NGSIM_TXT)
    raw = _raw_txt().sort_values(["Vehicle_ID", "Frame_ID"]).reset_index(drop=True)
    assert t.road_names == ("ngsim/us-101/ngsim_us101_tiny",)
    assert t.sources == (str(NGSIM_TXT),)
    assert len(t) == len(raw)
    assert_sorted(t)
    np.testing.assert_array_equal(t.vehicle, raw["Vehicle_ID"])
    np.testing.assert_allclose(t.time, raw["Frame_ID"] / 10.0, rtol=0, atol=0)
    np.testing.assert_allclose(t.lat, raw["Local_X"] * FT, rtol=1e-15)
    np.testing.assert_allclose(t.lon, (raw["Local_Y"] - raw["v_Length"] / 2) * FT, rtol=1e-14)
    np.testing.assert_allclose(t.length, raw["v_Length"] * FT, rtol=1e-15)
    np.testing.assert_allclose(t.width, raw["v_Width"] * FT, rtol=1e-15)
    np.testing.assert_allclose(t.speed, raw["v_Vel"] * FT, rtol=1e-15)
    np.testing.assert_array_equal(t.cls, raw["v_Class"])
    assert set(np.unique(t.cls)) == {1, 2, 3}


def test_ngsim_txt_one_row_by_hand():
    # first line of the fixture: vehicle 11, frame 100, Local_X 6.000, Local_Y 60.000 (front), 15.5 ft long,
    # 6.2 ft wide, 44.00 ft/s, lane 1
    r = _rows(read_ngsim(NGSIM_TXT), "ngsim/us-101/ngsim_us101_tiny", 11).iloc[0]
    assert r["time"] == 10.0
    assert r["lat"] == pytest.approx(1.8288, abs=1e-12)
    assert r["lon"] == pytest.approx((60.0 - 7.75) * 0.3048, abs=1e-12) and r["lon"] == pytest.approx(15.9258)
    assert r["length"] == pytest.approx(4.7244) and r["width"] == pytest.approx(1.88976)
    assert r["speed"] == pytest.approx(13.4112)
    assert (r["lane"], r["cls"]) == (1, 2)


def test_ngsim_txt_lane_changes_kept():
    t = read_ngsim(NGSIM_TXT)
    road = t.road_names[0]
    assert list(pd.unique(_rows(t, road, 11)["lane"])) == [1, 2]  # to the right
    assert list(pd.unique(_rows(t, road, 16)["lane"])) == [4, 3]  # to the left
    # lat increases toward higher lane ids
    v11 = _rows(t, road, 11)
    assert v11["lat"].iloc[-1] > v11["lat"].iloc[0]


def test_us101_lane_clamp():
    raw = _raw_txt().sort_values(["Vehicle_ID", "Frame_ID"]).reset_index(drop=True)
    assert {7, 8} <= set(raw["Lane_ID"])
    t = read_ngsim(NGSIM_TXT)
    np.testing.assert_array_equal(t.lane, np.minimum(raw["Lane_ID"], 6))
    road = t.road_names[0]
    assert list(pd.unique(_rows(t, road, 14)["lane"])) == [6, 5]  # on-ramp 7 -> auxiliary 6 -> 5
    assert list(pd.unique(_rows(t, road, 15)["lane"])) == [5, 6]  # 5 -> auxiliary 6 -> off-ramp 8
    unclamped = read_ngsim(NGSIM_TXT, clamp_us101_lanes=False)
    np.testing.assert_array_equal(unclamped.lane, raw["Lane_ID"])
    i80 = read_ngsim(NGSIM_TXT, location="i-80")  # the location given wins over the path
    assert i80.road_names == ("ngsim/i-80/ngsim_us101_tiny",)
    np.testing.assert_array_equal(i80.lane, raw["Lane_ID"])


def test_ngsim_txt_location_from_name_or_argument(tmp_path):
    plain = tmp_path / "sim.txt"
    shutil.copy(NGSIM_TXT, plain)
    t = read_ngsim(plain)
    assert t.road_names == ("ngsim/sim",) and t.lane.max() == 8  # unknown location: no clamp
    t = read_ngsim(plain, location="US101")
    assert t.road_names == ("ngsim/us-101/sim",) and t.lane.max() == 6
    period = tmp_path / "trajectories-0805am-0820am.txt"  # a US-101 period name
    shutil.copy(NGSIM_TXT, period)
    assert read_ngsim(period).road_names == ("ngsim/us-101/trajectories-0805am-0820am",)
    i80 = tmp_path / "trajectories-0400-0415.txt"  # an I-80 period name
    shutil.copy(NGSIM_TXT, i80)
    t = read_ngsim(i80)
    assert t.road_names == ("ngsim/i-80/trajectories-0400-0415",) and t.lane.max() == 8
    folder = tmp_path / "I-80" / "run1.txt"  # a folder naming the location
    folder.parent.mkdir()
    shutil.copy(NGSIM_TXT, folder)
    assert read_ngsim(folder).road_names == ("ngsim/i-80/run1",)


def test_ngsim_layout_told_by_content_not_extension(tmp_path, peachtree_path):
    as_csv = tmp_path / "us101_renamed.csv"
    shutil.copy(NGSIM_TXT, as_csv)
    a, b = read_ngsim(NGSIM_TXT), read_ngsim(as_csv)
    np.testing.assert_array_equal(a.lon, b.lon)
    as_txt = tmp_path / "portal.txt"
    shutil.copy(peachtree_path, as_txt)
    assert len(read_ngsim(as_txt)) == 5000
    commas = tmp_path / "commas.txt"  # the 18 columns separated by commas, no header
    _raw_txt().to_csv(commas, header=False, index=False)
    np.testing.assert_array_equal(read_ngsim(commas).lon, a.lon)
    gz = tmp_path / "us101.txt.gz"
    import gzip

    gz.write_bytes(gzip.compress(NGSIM_TXT.read_bytes()))
    t = read_ngsim(gz)
    assert t.road_names == ("ngsim/us-101/us101",)
    np.testing.assert_array_equal(t.lon, a.lon)


def test_ngsim_txt_columns_with_a_header(tmp_path):
    path = tmp_path / "with_header.csv"
    _raw_txt().rename(columns=str.lower).to_csv(path, index=False)  # names matched ignoring case
    np.testing.assert_array_equal(read_ngsim(path).lon, read_ngsim(NGSIM_TXT).lon)


def test_chunked_reading_is_seamless(monkeypatch, peachtree, peachtree_path, tmp_path):
    from pip_native.io import tables

    monkeypatch.setattr(tables, "CHUNK_ROWS", 97)  # several chunks per file
    t = read_ngsim(peachtree_path)
    for name, col in peachtree.columns.items():
        np.testing.assert_array_equal(t.columns[name], col, err_msg=name)
    path = _txt_field(200, "v_Vel", "x")(tmp_path)  # line numbers count across chunks
    with pytest.raises(FormatError, match=r"line 200, column 'v_Vel'"):
        read_ngsim(path)
    h = read_highd(HIGHD)
    monkeypatch.setattr(tables, "CHUNK_ROWS", 1_000_000)
    np.testing.assert_array_equal(h.lon, read_highd(HIGHD).lon)


def test_several_files_are_several_roads(tmp_path):
    # the second file holds the same vehicles 100 s later (an identical copy is refused as a duplicate input)
    second = tmp_path / "trajectories-0820am-0835am.txt"
    second.write_text(
        "".join(
            " ".join(f if i != 1 else str(int(f) + 1000) for i, f in enumerate(line.split())) + "\n"
            for line in NGSIM_TXT.read_text().splitlines()
        )
    )
    t = read_ngsim([NGSIM_TXT, second])
    assert t.road_names == ("ngsim/us-101/ngsim_us101_tiny", "ngsim/us-101/trajectories-0820am-0835am")
    assert len(t) == 2 * len(read_ngsim(NGSIM_TXT))
    assert_sorted(t)


def _portal_csv(path: Path, location="us-101", raw=None) -> pd.DataFrame:
    """The fixture's rows in the portal layout: the 6 arterial columns empty, Location last, rows shuffled."""
    raw = _raw_txt() if raw is None else raw
    df = raw.copy()
    for c in ("O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement"):
        df[c] = np.nan
    df["Location"] = location
    df = df[list(CSV_COLUMNS)].rename(columns={"v_Length": "v_length"})
    df = df.sample(frac=1.0, random_state=3)
    df.to_csv(path, index=False)
    return df


def test_portal_csv_equals_txt_and_clamps_us101(tmp_path):
    path = tmp_path / "export.csv"
    _portal_csv(path)
    t, ref = read_ngsim(path), read_ngsim(NGSIM_TXT)
    assert t.road_names == ("ngsim/us-101/export",)
    for name, col in ref.columns.items():
        np.testing.assert_array_equal(t.columns[name], col, err_msg=name)
    assert t.lane.max() == 6


def test_portal_csv_location_filter(tmp_path, peachtree_path):
    mixed = tmp_path / "mixed.csv"
    us = _portal_csv(tmp_path / "us.csv")
    pt = pd.read_csv(peachtree_path)
    lk = pt[pt["Vehicle_ID"] < 100].assign(Location="lankershim")
    pd.concat([pt, us, lk]).to_csv(mixed, index=False)
    with pytest.raises(FormatError) as e:
        read_ngsim(mixed)
    msg = str(e.value)
    assert "mixed.csv" in msg and "lankershim, peachtree, us-101" in msg and "location=" in msg
    with pytest.raises(FormatError, match=r"mixed\.csv.*no rows of location 'i-80'.*lankershim, peachtree, us-101"):
        read_ngsim(mixed, location="i-80")
    us_t = read_ngsim(mixed, location="US-101")
    assert us_t.road_names == ("ngsim/us-101/mixed",) and len(us_t) == len(us)
    lk_t = read_ngsim(mixed, location="Lankershim")
    assert len(lk_t) == len(lk) and all(n.startswith("ngsim/lankershim/mixed/") for n in lk_t.road_names)
    assert len(read_ngsim(mixed, location="peachtree")) == 5000


# ----------------------------------------------------------------------------------------------- Peachtree


def test_peachtree_sample_reads(peachtree, peachtree_path):
    t = peachtree
    assert len(t) == 5000
    assert_sorted(t)
    # two recording periods (vehicle ids and frames restart), each split by direction (northbound, southbound)
    stem = "ngsim/peachtree/ngsim_peachtree_sample"
    assert t.road_names == (f"{stem}/p1/nb", f"{stem}/p1/sb", f"{stem}/p2/nb", f"{stem}/p2/sb")
    assert np.bincount(t.road).tolist() == [4016, 1, 955, 28]
    assert t.sources == (str(peachtree_path),)
    assert read_ngsim(peachtree_path, location="peachtree").road_names == t.road_names
    assert read_ngsim(peachtree_path, location="PeachTree").road_names == t.road_names
    assert set(np.unique(t.cls)) == {2, 3}
    assert set(np.unique(t.lane)) == {1, 2, 11}  # 11: a left-turn bay; arterial lanes are not clamped


def test_peachtree_known_vehicles(peachtree):
    stem = "ngsim/peachtree/ngsim_peachtree_sample"
    # vehicle 70 appears in both periods as two different vehicles (16.5 ft and 17.5 ft long)
    first = _rows(peachtree, f"{stem}/p1/nb", 70)
    second = _rows(peachtree, f"{stem}/p2/nb", 70)
    assert (len(first), len(second)) == (381, 19)
    assert first["length"].iloc[0] == pytest.approx(16.5 * FT) and second["length"].iloc[0] == pytest.approx(17.5 * FT)
    # its first row of period 1 (frame 225): Local_X 14.648, Local_Y 11.324, 6.27 ft/s
    r = first.iloc[0]
    assert r["time"] == pytest.approx(22.5, abs=1e-12)
    assert r["lat"] == pytest.approx(14.648 * FT) and r["lon"] == pytest.approx((11.324 - 8.25) * FT)
    assert r["speed"] == pytest.approx(6.27 * FT) and r["width"] == pytest.approx(7.0 * FT)
    # vehicle 352, southbound: travels toward decreasing Local_Y, so its road is mirrored
    sb = _rows(peachtree, f"{stem}/p2/sb", 352)
    assert len(sb) == 20
    r = sb.iloc[0]  # frame 3361 (line 4474): Local_X -4.204, Local_Y 60.265, 15.0 x 6.5 ft, 30.43 ft/s, lane 1
    assert r["time"] == pytest.approx(336.1, abs=1e-12)
    assert r["lon"] == pytest.approx((-60.265 - 7.5) * FT, abs=1e-12)
    assert r["lat"] == pytest.approx(4.204 * FT, abs=1e-12)
    assert (r["length"], r["width"], r["speed"]) == pytest.approx((15.0 * FT, 6.5 * FT, 30.43 * FT))
    assert (r["lane"], r["cls"]) == (1, 2)
    assert (np.diff(sb["lon"]) > 0).all()  # now toward +lon


def test_peachtree_every_road_moves_toward_plus_lon_lanes_to_the_right(peachtree):
    df = peachtree.to_pandas()
    for road, g in df.groupby("road", observed=True):
        moved = g.groupby("vehicle")["lon"].agg(lambda s: s.iloc[-1] - s.iloc[0])
        assert moved.sum() >= 0, road
        by_lane = g[g["lane"] < 10].groupby("lane")["lat"].mean()  # through lanes 1, 2
        assert by_lane.is_monotonic_increasing, road


# ----------------------------------------------------------------------------------------------- highD


def _highd_raw(rec="01"):
    tracks = pd.read_csv(HIGHD / f"{rec}_tracks.csv")
    meta = pd.read_csv(HIGHD / f"{rec}_tracksMeta.csv")
    return tracks.merge(meta[["id", "class", "drivingDirection"]], on="id")


def test_highd_direction_1_is_mirrored():
    t = read_highd(HIGHD, recordings=1)
    assert t.road_names == ("highd/01/dir1", "highd/01/dir2")
    assert_sorted(t)
    raw = _highd_raw().query("drivingDirection == 1").sort_values(["id", "frame"]).reset_index(drop=True)
    d1 = t.road_slice(0)
    np.testing.assert_array_equal(d1.vehicle, raw["id"])
    np.testing.assert_allclose(d1.lon, -(raw["x"] + raw["width"] / 2), rtol=1e-15)
    np.testing.assert_allclose(d1.lat, -(raw["y"] + raw["height"] / 2), rtol=1e-15)
    np.testing.assert_allclose(d1.time, raw["frame"] / 25.0, rtol=0, atol=0)
    np.testing.assert_allclose(d1.length, raw["width"])
    np.testing.assert_allclose(d1.width, raw["height"])
    np.testing.assert_allclose(d1.speed, np.hypot(raw["xVelocity"], raw["yVelocity"]))
    # three upper lanes (laneId 2, 3, 4 from the top); the lane next to the median (laneId 4) is the leftmost
    np.testing.assert_array_equal(d1.lane, 5 - raw["laneId"])
    df = d1.to_pandas()
    for v, g in df.groupby("vehicle"):
        assert (np.diff(g["lon"]) > 0).all(), v  # every track now moves toward +lon
    lanes = df.groupby("vehicle")["lane"].agg(["first", "last"])
    assert lanes.loc[1].tolist() == [1, 1] and lanes.loc[2].tolist() == [3, 3]
    assert lanes.loc[3].tolist() == [2, 1]  # a change to the left (toward the median, +y in the image)
    assert df.groupby("lane")["lat"].mean().is_monotonic_increasing  # lat grows to the driver's right
    assert dict(df.groupby("vehicle")["cls"].first()) == {1: 2, 2: 3, 3: 2}


def test_highd_direction_2_unchanged_apart_from_lanes():
    t = read_highd(HIGHD, recordings=[1])
    raw = _highd_raw().query("drivingDirection == 2").sort_values(["id", "frame"]).reset_index(drop=True)
    d2 = t.road_slice(1)
    np.testing.assert_allclose(d2.lon, raw["x"] + raw["width"] / 2, rtol=1e-15)
    np.testing.assert_allclose(d2.lat, raw["y"] + raw["height"] / 2, rtol=1e-15)
    np.testing.assert_array_equal(d2.lane, raw["laneId"] - 5)  # lower lanes are laneId 6, 7
    df = d2.to_pandas()
    lanes = df.groupby("vehicle")["lane"].agg(["first", "last"])
    assert lanes.loc[4].tolist() == [1, 2] and lanes.loc[5].tolist() == [2, 2] and lanes.loc[6].tolist() == [1, 1]
    assert df.groupby("lane")["lat"].mean().is_monotonic_increasing
    assert dict(df.groupby("vehicle")["cls"].first()) == {4: 2, 5: 3, 6: 2}


def test_highd_one_row_by_hand():
    t = read_highd(HIGHD, recordings="01")
    # 01_tracks.csv line 2: frame 1, vehicle 1, x 402.73, y 16.91, box 4.55 x 1.92, xVelocity -33, laneId 4
    r = _rows(t, "highd/01/dir1", 1).iloc[0]
    assert (r["time"], r["lane"], r["cls"]) == (0.04, 1, 2)
    assert r["lon"] == pytest.approx(-(402.73 + 4.55 / 2)) and r["lat"] == pytest.approx(-(16.91 + 1.92 / 2))
    assert (r["length"], r["width"], r["speed"]) == pytest.approx((4.55, 1.92, 33.0))


def test_highd_recording_selection(tmp_path):
    both = read_highd(HIGHD)
    assert both.road_names == ("highd/01/dir1", "highd/01/dir2", "highd/02/dir1", "highd/02/dir2")
    assert len(both) == len(read_highd(HIGHD, recordings=1)) + len(read_highd(HIGHD, recordings=2))
    two = read_highd(HIGHD, recordings=["02"])
    assert two.road_names == ("highd/02/dir1", "highd/02/dir2")
    # recording 02 has two lanes each way: laneIds 2, 3 (upper) and 5, 6 (lower)
    assert _rows(two, "highd/02/dir1", 1)["lane"].tolist() == [1] * 30  # laneId 3, next to the median
    assert _rows(two, "highd/02/dir2", 2)["lane"].tolist() == [2] * 30  # laneId 6, the right lane
    files = sorted(HIGHD.glob("02_*.csv"))
    assert np.array_equal(read_highd(files).lon, two.lon)
    with pytest.raises(ValueError, match=r"no files of recording 03; found 01, 02"):
        read_highd(HIGHD, recordings=3)
    # a folder holding an incomplete recording is fine while it is not selected
    part = tmp_path / "part"
    shutil.copytree(HIGHD, part)
    (part / "02_tracks.csv").unlink()
    assert read_highd(part, recordings=1).road_names == ("highd/01/dir1", "highd/01/dir2")


# ----------------------------------------------------------------------------------------------- bad input


def _lines(path: Path) -> list:
    return path.read_text().splitlines(keepends=True)


def _edit_line(src: Path, dst: Path, lineno: int, fn) -> Path:
    lines = _lines(src)
    lines[lineno - 1] = fn(lines[lineno - 1])
    dst.write_text("".join(lines))
    return dst


def _txt_field(lineno: int, column: str, value: str):
    def edit(tmp):
        def fn(line):
            f = line.split()
            f[TXT_COLUMNS.index(column)] = value
            return " ".join(f) + "\n"

        return _edit_line(NGSIM_TXT, tmp / "t.txt", lineno, fn)

    return edit


def _txt_text(fn):
    def edit(tmp):
        p = tmp / "t.txt"
        p.write_text(fn(NGSIM_TXT.read_text()))
        return p

    return edit


def _peach_csv(fn):
    def edit(tmp):
        df = pd.read_csv(PEACHTREE, dtype=str, keep_default_na=False)
        p = tmp / "p.csv"
        fn(df).to_csv(p, index=False)
        return p

    return edit


def _peach_cell(row: int, column: str, value: str):
    def fn(df):
        df.loc[row, column] = value
        return df

    return _peach_csv(fn)


NGSIM_BAD = {
    "non-numeric": (_txt_field(5, "Local_Y", "12.3.4"), ["t.txt", "line 5", "'Local_Y'", "'12.3.4' is not a number"]),
    "nan": (_txt_field(7, "v_Vel", "NaN"), ["t.txt", "line 7", "'v_Vel'", "missing value"]),
    "empty-field-csv": (_peach_cell(10, "Local_X", ""), ["p.csv", "line 12", "'Local_X'", "missing value"]),
    "non-numeric-csv": (_peach_cell(0, "v_Vel", "fast"), ["p.csv", "line 2", "'v_Vel'", "'fast' is not a number"]),
    "fraction-id": (_txt_field(3, "Lane_ID", "2.5"), ["t.txt", "line 3", "'Lane_ID'", "not a whole number"]),
    "inf": (_txt_field(4, "Local_X", "inf"), ["t.txt", "line 4", "'Local_X'", "non-finite"]),
    "class": (_txt_field(9, "v_Class", "5"), ["t.txt", "line 9", "vehicle 11", "v_Class 5"]),
    "size": (_txt_field(9, "v_Length", "0"), ["t.txt", "line 9", "vehicle 11", "v_Length 0.0 is not a positive"]),
    "duplicate": (
        _txt_text(lambda s: s + s.splitlines(keepends=True)[2]),
        ["t.txt", "line 229", "vehicle 11", "second row for frame 102", "first is on line 3"],
    ),
    "duplicate-csv": (
        _peach_csv(lambda df: pd.concat([df, df.iloc[[7]]])),
        ["p.csv", "line 5002", "vehicle", "second row for frame", "first is on line 9"],
    ),
    "empty": (_txt_text(lambda s: ""), ["t.txt", "empty"]),
    "blank": (_txt_text(lambda s: "\n  \n"), ["t.txt", "empty"]),
    "truncated": (_txt_text(lambda s: s[:-40]), ["t.txt", "line 228", "fields", "truncated"]),
    "short-line": (
        _txt_text(lambda s: s.replace(s.splitlines()[20], " ".join(s.splitlines()[20].split()[:12]))),
        ["t.txt", "line 21", "has 12 fields", "18"],
    ),
    "long-line": (
        _txt_text(lambda s: s.replace(s.splitlines()[30], s.splitlines()[30] + " 7")),
        ["t.txt", "line 31", "has 19 fields", "18"],
    ),
    "wrong-width": (
        _txt_text(lambda s: "\n".join(" ".join(line.split()[:17]) for line in s.splitlines())),
        ["t.txt", "line 1", "has 17 fields", "18"],
    ),
    "missing-column": (
        _peach_csv(lambda df: df.drop(columns="Lane_ID")),
        ["p.csv", "line 1", "missing column Lane_ID"],
    ),
    "extra-column": (
        _peach_csv(lambda df: df.assign(Weather="rain")),
        ["p.csv", "line 1", "unexpected column Weather"],
    ),
    "header-only": (_peach_csv(lambda df: df.iloc[:0]), ["p.csv", "no data rows"]),
    "unknown-location": (
        lambda tmp: (PEACHTREE, "i-80"),
        ["ngsim_peachtree_sample.csv", "no rows of location 'i-80'", "it holds peachtree"],
    ),
    "duplicate-across-directions": (
        _peach_csv(lambda df: pd.concat([df, df.iloc[[7]].assign(Direction="4.0")])),
        ["p.csv", "line 5002", "second row for frame", "first is on line 9"],
    ),
    "clock": (
        _peach_csv(
            lambda df: df.assign(Global_Time=(df["Global_Time"].astype("int64") + 5000 * (df.index % 10)).astype(str))
        ),
        ["p.csv", "20 recording periods", "Global_Time"],
    ),
    "backwards-freeway": (
        _txt_text(
            lambda s: "\n".join(
                " ".join(f if i != 5 else f"{-float(f):.3f}" for i, f in enumerate(line.split()))
                for line in s.splitlines()
            )
        ),
        ["t.txt", "decreasing Local_Y"],
    ),
    "folder": (lambda tmp: tmp, ["is a folder"]),
}


@pytest.mark.parametrize("case", list(NGSIM_BAD))
def test_ngsim_bad_input(tmp_path, case):
    make, expect = NGSIM_BAD[case]
    made = make(tmp_path)
    path, location = made if isinstance(made, tuple) else (made, None)
    with pytest.raises(FormatError) as e:
        read_ngsim(path, location=location)
    msg = str(e.value)
    assert isinstance(e.value, ValueError)
    assert str(path) in msg
    for part in expect:
        assert part in msg, f"{part!r} not in {msg!r}"


def test_missing_paths_raise_file_not_found(tmp_path):
    gone = tmp_path / "nope.txt"
    with pytest.raises(FileNotFoundError, match=re.escape(str(gone))):
        read_ngsim([NGSIM_TXT, gone])
    with pytest.raises(FileNotFoundError, match=re.escape(str(tmp_path / "no-folder"))):
        read_highd(tmp_path / "no-folder")


def test_format_error_fields(tmp_path):
    path = _txt_field(5, "Local_Y", "x")(tmp_path)
    with pytest.raises(FormatError) as e:
        read_ngsim(path)
    assert (e.value.path, e.value.line, e.value.column) == (str(path), 5, "Local_Y")
    import pickle

    again = pickle.loads(pickle.dumps(e.value))
    assert str(again) == str(e.value) and again.line == 5


def _highd_copy(tmp: Path) -> Path:
    folder = tmp / "highd"
    shutil.copytree(HIGHD, folder)
    return folder


def _highd_csv(name: str, fn):
    def edit(tmp):
        folder = _highd_copy(tmp)
        df = pd.read_csv(folder / name, dtype=str, keep_default_na=False)
        fn(df).to_csv(folder / name, index=False)
        return folder, folder / name

    return edit


def _highd_cell(name: str, row: int, column: str, value: str):
    def fn(df):
        df.loc[row, column] = value
        return df

    return _highd_csv(name, fn)


def _highd_text(name: str, fn):
    def edit(tmp):
        folder = _highd_copy(tmp)
        (folder / name).write_text(fn((folder / name).read_text()))
        return folder, folder / name

    return edit


def _highd_remove(name: str):
    def edit(tmp):
        folder = _highd_copy(tmp)
        (folder / name).unlink()
        return folder, folder / name

    return edit


T, M, R = "01_tracks.csv", "01_tracksMeta.csv", "01_recordingMeta.csv"
HIGHD_BAD = {
    "missing-recordingMeta": (_highd_remove(R), [R, "recording 01 lacks 01_recordingMeta.csv"]),
    "missing-tracks": (_highd_remove(T), [T, "recording 01 lacks 01_tracks.csv"]),
    "missing-tracksMeta": (_highd_remove(M), [M, "recording 01 lacks 01_tracksMeta.csv"]),
    "id-not-in-meta": (_highd_csv(M, lambda df: df[df["id"] != "6"]), [T, "vehicle 6", "line 247", f"is not in {M}"]),
    "id-not-in-tracks": (_highd_csv(T, lambda df: df[df["id"] != "6"]), [M, "vehicle 6", "line 7", f"no rows in {T}"]),
    "missing-column": (_highd_csv(T, lambda df: df.drop(columns="laneId")), [T, "line 1", "missing column laneId"]),
    "extra-column": (_highd_csv(M, lambda df: df.assign(colour="red")), [M, "line 1", "unexpected column colour"]),
    "non-numeric": (_highd_cell(T, 8, "x", "abc"), [T, "line 10", "'x'", "'abc' is not a number"]),
    "nan": (_highd_cell(T, 12, "yVelocity", "NaN"), [T, "line 14", "'yVelocity'", "missing value"]),
    "duplicate": (
        _highd_text(T, lambda s: s + s.splitlines(keepends=True)[3]),
        [T, "line 287", "vehicle 1", "second row for frame 3", "first is on line 4"],
    ),
    "empty": (_highd_text(T, lambda s: ""), [T, "empty"]),
    "truncated": (_highd_text(T, lambda s: s[:-30]), [T, "line 286", "fields", "truncated"]),
    "lane-out-of-range": (_highd_cell(T, 0, "laneId", "6"), [T, "line 2", "vehicle 1", "laneId 6", "2 to 4"]),
    "direction-mismatch": (
        _highd_cell(M, 0, "drivingDirection", "2"),
        [T, "vehicle 1", "toward -x", "drivingDirection 2"],
    ),
    "direction-code": (_highd_cell(M, 1, "drivingDirection", "3"), [M, "line 3", "vehicle 2", "not 1 or 2"]),
    "class": (_highd_cell(M, 2, "class", "Bus"), [M, "line 4", "vehicle 3", "'Bus' is not Car or Truck"]),
    "rows-missing": (
        _highd_text(T, lambda s: "".join(line for i, line in enumerate(s.splitlines(keepends=True)) if i != 70)),
        [T, "vehicle 2", "has 49 rows", "numFrames 50"],
    ),
    "markings": (_highd_cell(R, 0, "upperLaneMarkings", "8.5;x"), [R, "line 2", "'upperLaneMarkings'", "y positions"]),
    "markings-order": (_highd_cell(R, 0, "lowerLaneMarkings", "24.00;21.00"), [R, "increasing"]),
    "recording-id": (_highd_cell(R, 0, "id", "7"), [R, "says recording 7"]),
    "meta-duplicate": (
        _highd_csv(M, lambda df: pd.concat([df, df.iloc[[1]]])),
        [M, "line 8", "vehicle 2", "first is on line 3"],
    ),
    "header-only": (_highd_csv(M, lambda df: df.iloc[:0]), [M, "no data rows"]),
}


@pytest.mark.parametrize("case", list(HIGHD_BAD))
def test_highd_bad_input(tmp_path, case):
    make, expect = HIGHD_BAD[case]
    folder, _ = make(tmp_path)
    with pytest.raises(FormatError) as e:
        read_highd(folder)
    msg = str(e.value)
    assert msg.startswith(str(folder / expect[0])), msg  # the file at fault, in full
    for part in expect:
        assert part in msg, f"{part!r} not in {msg!r}"


def test_highd_bad_arguments(tmp_path):
    stray = tmp_path / "notes.csv"
    stray.write_text("a,b\n1,2\n")
    with pytest.raises(FormatError, match=r"notes\.csv.*not named like a highD file"):
        read_highd([stray])
    (tmp_path / "empty").mkdir()
    with pytest.raises(FormatError, match=r"empty.*holds no highD files"):
        read_highd(tmp_path / "empty")
    twice = _highd_copy(tmp_path)
    with pytest.raises(FormatError, match=r"recording 01 is given twice"):
        read_highd([HIGHD, twice])
    with pytest.raises(ValueError, match=r"'first' is not a recording number"):
        read_highd(HIGHD, recordings=["first"])
