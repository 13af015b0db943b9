"""Nothing lost, nothing left behind (issue #12, class 5) and no silent degradation of best.pt (class 8).

A full disk (a small tmpfs where this machine lets us mount one, and everywhere RLIMIT_FSIZE in a subprocess with
SIGXFSZ ignored, which turns a write past the limit into EFBIG), an output under a regular file, ``kill -9`` in
the middle of a write, ``--overwrite`` over a directory holding a user's file, and training runs that died before
their first checkpoint. Every check asserts a clear error, no temporary left, the previous output intact and that
the next run succeeds. The processes that must die (or may hit a limit) are subprocesses: a SIGBUS or a SIGKILL
there cannot take pytest with it.
"""

import contextlib
import csv
import errno
import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

import pip_native
from pip_native import _atomic, cli
from pip_native.checkpoint import load_checkpoint, save_atomic
from pip_native.data import preprocess
from pip_native.data.synthetic import highway_tracks
from pip_native.training import RunError, RunWarning, TrainConfig, train

ROOT = Path(__file__).resolve().parents[2]
TINY = dict(
    epochs_mse=1,
    epochs_nll=1,
    batch_size=4,
    max_batches=3,
    val_batches=1,
    val_batch_size=8,
    checkpoint_every=100,
    log_every=1,
    progress=False,
    threads=1,
)
N_ROWS = 12_000


def _env():
    """The subprocesses import the pip_native under test (installed, sanitized or a source tree with its core)."""
    here = str(Path(pip_native.__file__).resolve().parents[1])
    return {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "PYTHONPATH": here + os.pathsep + os.environ.get("PYTHONPATH", ""),
        "PYTHONUNBUFFERED": "1",
    }


def _python(*parts: str, timeout=240, wait=True, cwd=None):
    """Runs the code ``parts`` (each dedented) in a fresh interpreter (the pip_native under test; -P keeps the
    source tree of the working directory off sys.path); returns the CompletedProcess (or the Popen with
    ``wait=False``)."""
    cmd = [sys.executable, "-P", "-c", "\n".join(textwrap.dedent(c) for c in parts)]
    if not wait:
        return subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd)
    return subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=timeout, cwd=cwd)


#: a subprocess preamble: writes past LIMIT bytes fail with EFBIG instead of killing the process
LIMIT = """
import resource, signal
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
def limit(n):
    resource.setrlimit(resource.RLIMIT_FSIZE, (n, resource.RLIM_INFINITY))
"""


def _files(d: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir()) if p.is_file()}


def _temps(d: Path) -> list:
    return sorted(p.name for p in d.iterdir() if _atomic.is_ours(p.name) or ".tmp" in p.name)


def _cli(capsys, *argv):
    """(exit status, stderr) of the command line; an OSError escaping cli.main (mapped to one line by the
    command line's own handler) is returned as (None, its text)."""
    try:
        rc = cli.main([str(a) for a in argv])
    except OSError as exc:
        return None, str(exc)
    return rc, capsys.readouterr().err


@pytest.fixture(scope="module")
def tracks():
    return highway_tracks(N_ROWS, seed=3)


@pytest.fixture
def dataset(tmp_path, tracks):
    out = tmp_path / "ds"
    preprocess(tracks, out, progress=False)
    return out


@contextlib.contextmanager
def tmpfs(where: Path, size: str, options: str = ""):
    where.mkdir(parents=True, exist_ok=True)
    p = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}{options}", "tmpfs", str(where)], capture_output=True, text=True
    )
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root and mount permission): {p.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


# ------------------------------------------------------------------------------------------ disk full: tmpfs


def test_preprocess_into_a_full_tmpfs_is_an_error_not_a_sigbus(tmp_path):
    """The dataset (~900 kB) does not fit a 256 kB tmpfs: ENOSPC, named, nothing left (the memory-mapped writer
    this replaces died of SIGBUS here)."""
    with tmpfs(tmp_path / "small", "256k") as mnt:
        p = _python(f"""
            from pip_native.data import preprocess
            from pip_native.data.synthetic import highway_tracks
            try:
                preprocess(highway_tracks({N_ROWS}, seed=3), {str(mnt / "ds")!r}, progress=False)
            except OSError as exc:
                print("ERRNO", exc.errno, "|", exc.strerror, "|", exc.filename)
            """)
        assert p.returncode == 0, f"died with {p.returncode} (-7 is SIGBUS): {p.stderr[-2000:]}"
        assert f"ERRNO {errno.ENOSPC} | " in p.stdout and "no space left on device" in p.stdout
        assert str(mnt / "ds") in p.stdout
        assert list(mnt.iterdir()) == []  # no temporary directory left


def test_read_only_output_is_refused_up_front(tmp_path, tracks):
    with tmpfs(tmp_path / "ro", "1m", ",ro") as mnt:
        with pytest.raises(OSError, match="read-only file system") as e:
            preprocess(tracks, mnt / "ds", progress=False)
        assert e.value.errno == errno.EROFS
        with pytest.raises(OSError, match="read-only"):
            save_atomic({"x": 1}, mnt / "run" / "last.pt")
        with pytest.raises(OSError, match="read-only"):
            _atomic.ensure_dir(mnt / "plans", "--out")


# ------------------------------------------------------------------------------- disk full: RLIMIT_FSIZE


def test_preprocess_past_the_file_size_limit_keeps_the_old_dataset(dataset):
    before = _files(dataset)
    p = _python(
        LIMIT,
        f"""
        from pip_native.data import preprocess
        from pip_native.data.synthetic import highway_tracks
        tracks = highway_tracks({N_ROWS}, seed=4)
        limit(20_000)
        try:
            preprocess(tracks, {str(dataset)!r}, overwrite=True, progress=False)
        except OSError as exc:
            print("ERRNO", exc.errno, "|", exc.strerror, "|", exc.filename)
        """,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert f"ERRNO {errno.EFBIG} | file size limit exceeded while writing the dataset" in p.stdout
    assert _files(dataset) == before  # the previous dataset, byte for byte
    assert _temps(dataset.parent) == []


def test_checkpoint_past_the_file_size_limit_then_restart(dataset, tmp_path, capsys):
    """A checkpoint that cannot be written: a clear error, no temporary file; the run died before its first
    checkpoint, so the same command again starts it from scratch (with a note) and completes."""
    run = tmp_path / "run"
    argv = [
        "train",
        "--data",
        dataset,
        "--out",
        run,
        "--model",
        "slstm",
        "--epochs-mse",
        1,
        "--epochs-nll",
        0,
        "--batch-size",
        4,
        "--max-batches",
        2,
        "--val-batches",
        1,
        "--threads",
        1,
        "--log-every",
        1,
        "--no-progress",
    ]
    p = _python(
        LIMIT,
        f"""
        import sys
        from pip_native import cli
        limit(30_000)   # config.json and log.csv fit; a checkpoint (~100 kB) does not
        try:
            cli.main({[str(a) for a in argv]!r})
        except OSError as exc:
            print("ERRNO", exc.errno, "|", exc.strerror, "|", exc.filename)
        """,
    )
    assert p.returncode in (0, 2), p.stderr[-2000:]
    text = p.stdout + p.stderr
    assert "file size limit exceeded while writing last.pt" in text, text[-2000:]
    assert sorted(x.name for x in run.iterdir() if x.is_file()) == ["config.json", "log.csv"]
    rc, err = _cli(capsys, *argv)
    assert rc == 0 and "stopped before its first checkpoint" in err and "starting it again" in err
    assert (run / "last.pt").is_file() and (run / "best.pt").is_file() and _temps(run) == []
    steps = [r["step"] for r in csv.DictReader(open(run / "log.csv")) if r["kind"] == "train"]
    assert steps == ["1", "2"]


def test_simulate_past_the_file_size_limit_keeps_the_old_output(tmp_path):
    from pip_native.sim import SumoNotFoundError
    from pip_native.sim.sumo_tools import find_binary

    try:
        find_binary("sumo")
    except SumoNotFoundError as exc:
        pytest.skip(f"SUMO is not installed (the sim extra): {exc}")
    out = tmp_path / "sim"
    code = f"""
        from pip_native.sim import simulate
        try:
            simulate("merge", 1.0, 3, {str(out)!r}, progress=False)
        except OSError as exc:
            print("ERRNO", exc.errno, "|", exc.strerror, "|", exc.filename)
        """
    p = _python(code)
    assert p.returncode == 0 and "ERRNO" not in p.stdout, p.stderr[-2000:]
    before = _files(out)
    for limit in (200_000, 3_000_000):  # SUMO's own output fails; then the NGSIM file
        p = _python(LIMIT, f"limit({limit})", code)
        assert p.returncode == 0, p.stderr[-2000:]
        assert f"ERRNO {errno.EFBIG} | file size limit exceeded" in p.stdout, p.stdout + p.stderr[-2000:]
        assert _files(out) == before and _temps(out) == []


# --------------------------------------------------------------------------- an output under a regular file


def test_output_under_a_regular_file(tmp_path, tracks, dataset, capsys):
    f = tmp_path / "file"
    f.write_text("not a directory")
    with pytest.raises(NotADirectoryError, match="regular file") as e:
        preprocess(tracks, f / "ds", progress=False)
    assert e.value.filename == str(f / "ds")
    with pytest.raises(RunError, match="regular file"):
        train(TrainConfig(str(dataset), str(f / "run"), model="slstm", **TINY))
    with pytest.raises(NotADirectoryError, match="regular file"):
        save_atomic({"x": 1}, f / "w.pt")
    from pip_native.evaluation import write_json

    with pytest.raises(NotADirectoryError, match="regular file"):
        write_json({}, f / "r.json")
    with pytest.raises(NotADirectoryError):
        _atomic.ensure_dir(f, "--out")
    rc, err = _cli(capsys, "evaluate", "--data", dataset, "--json", f / "r.json", "--max-batches", 1)
    assert rc in (None, 2) and "regular file" in err and str(f) in err
    assert f.read_text() == "not a directory"


# ------------------------------------------------------------------------------------------------- kill -9

KILLER = """
import os, signal
def die():
    os.kill(os.getpid(), signal.SIGKILL)
"""


def test_kill_during_preprocess_writes_then_rerun(dataset, tmp_path):
    """SIGKILL after the n-th array file is written (the temporary directory half full): the old dataset is
    intact, the stale temporary is recognised as a dead run's and removed by the next run, which succeeds."""
    before = _files(dataset)
    for n in (1, 12):
        p = _python(
            KILLER,
            f"""
            from pip_native.data import preprocessing
            from pip_native.data.synthetic import highway_tracks
            real, calls = preprocessing._write_concat, []
            def write(*a, **k):
                out = real(*a, **k)
                calls.append(1)
                if len(calls) == {n}:
                    die()
                return out
            preprocessing._write_concat = write
            preprocessing.preprocess(highway_tracks({N_ROWS}, seed=4), {str(dataset)!r}, overwrite=True,
                                progress=False, workers=1)
            """,
        )
        assert p.returncode == -signal.SIGKILL, p.stderr[-2000:]
        stale = _temps(tmp_path)
        assert len(stale) == 1 and stale[0].startswith(".ds.tmp-")
        assert _files(dataset) == before
    # a rename interrupted: the old dataset moved aside, the new one not yet in place
    p = _python(
        KILLER,
        f"""
        import os
        from pip_native.data import preprocessing
        from pip_native.data.synthetic import highway_tracks
        real, calls = os.rename, []
        def rename(a, b):
            calls.append(1)
            if len(calls) == 2:
                die()
            return real(a, b)
        os.rename = rename
        preprocessing.preprocess(highway_tracks({N_ROWS}, seed=4), {str(dataset)!r}, overwrite=True, progress=False)
        """,
    )
    assert p.returncode == -signal.SIGKILL
    assert not dataset.exists() and any(n.startswith(".ds.old-") for n in _temps(tmp_path))
    # the next run puts the previous dataset back first: without --overwrite it is refused, and intact
    with pytest.raises(FileExistsError):
        preprocess(highway_tracks(N_ROWS, seed=4), dataset, progress=False)
    assert _files(dataset) == before and _temps(tmp_path) == []
    preprocess(highway_tracks(N_ROWS, seed=4), dataset, overwrite=True, progress=False)
    assert _files(dataset) != before and _temps(tmp_path) == []


def test_kill_at_random_moments_of_preprocess(dataset, tmp_path):
    """SIGKILL after a delay: whatever the moment, the output is the old dataset or the whole new one, and the
    next run cleans up and succeeds."""
    from pip_native.data.format import open_arrays, read_manifest

    before = _files(dataset)
    code = f"""
        from pip_native.data import preprocess
        from pip_native.data.synthetic import highway_tracks
        print("go", flush=True)
        preprocess(highway_tracks(40_000, seed=5), {str(dataset)!r}, overwrite=True, progress=False)
        """
    for delay in (0.2, 0.6, 1.0, 1.4):
        proc = _python(code, wait=False)
        proc.stdout.readline()  # imports done
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        if not dataset.exists():  # between its two renames: the old dataset is aside, not lost
            assert any(n.startswith(".ds.old-") for n in _temps(tmp_path))
        elif _files(dataset) != before:  # it finished in time: a complete dataset
            open_arrays(dataset, read_manifest(dataset))
        # the next run on the same output removes what the killed one left, and succeeds
        preprocess(highway_tracks(N_ROWS, seed=3), dataset, overwrite=True, progress=False)
        assert _temps(tmp_path) == []
        before = _files(dataset)


def test_a_live_runs_temporary_is_left_alone(tmp_path):
    mine = tmp_path / f".ds.tmp-{os.getpid()}-0123abcd"
    mine.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    theirs = tmp_path / f".ds.tmp-{dead.pid}-0123abcd"
    theirs.mkdir()
    other = tmp_path / f".other.tmp-{dead.pid}-0123abcd"
    other.mkdir()
    assert _atomic.clean_stale(tmp_path, "ds") == [theirs.name]
    assert mine.is_dir() and not theirs.exists() and other.is_dir()


# ----------------------------------------------------------------------------------------------- overwrite


def test_overwrite_refuses_a_dataset_directory_with_a_users_file(dataset, tracks):
    before = _files(dataset)
    (dataset / "my_notes.txt").write_text("keep me")
    (dataset / "plots").mkdir()
    with pytest.raises(FileExistsError, match="my_notes.txt, plots") as e:
        preprocess(tracks, dataset, overwrite=True, progress=False)
    assert e.value.filename == str(dataset)
    assert (dataset / "my_notes.txt").read_text() == "keep me" and (dataset / "plots").is_dir()
    (dataset / "my_notes.txt").unlink()
    (dataset / "plots").rmdir()
    assert _files(dataset) == before
    # without them: replaced, and the files the old manifest listed (another grid) are gone
    preprocess(tracks, dataset, overwrite=True, grid="pip", progress=False)
    names = set(_files(dataset))
    assert "lane_nbr_row.npy" not in names and "nbr_row.npy" in names and _temps(dataset.parent) == []


def test_overwrite_of_a_dataset_deletes_only_its_files(tmp_path, tracks):
    """The old dataset is moved aside and only the files its manifest lists are deleted: a file that appears in
    it meanwhile (here: while the new one is being written) survives."""
    from pip_native.data import preprocessing

    out = tmp_path / "ds"
    preprocess(tracks, out, progress=False)
    old = out.with_name(".ds.old-1-00000000")
    os.rename(out, old)
    (old / "late.txt").write_text("mine")
    preprocessing._remove_dataset(old)
    assert sorted(p.name for p in old.iterdir()) == ["late.txt"]


# ---------------------------------------------------------------------- runs that died before a checkpoint


def _unstarted(cfg: TrainConfig):
    """A run killed before its first checkpoint: config.json and some log rows, no last.pt."""
    out = Path(cfg.out)
    p = _python(
        KILLER,
        f"""
        from pip_native import training as T
        real, calls = T.train_step, []
        def step(*a, **k):
            calls.append(1)
            if len(calls) == 3:
                die()
            return real(*a, **k)
        T.train_step = step
        T.train(T.TrainConfig(**{cfg.__dict__!r}))
        """,
    )
    assert p.returncode == -signal.SIGKILL, p.stderr[-2000:]
    assert (out / "config.json").is_file() and (out / "log.csv").is_file() and not (out / "last.pt").exists()
    return out


def test_restart_of_a_run_that_died_before_its_first_checkpoint(dataset, tmp_path):
    cfg = TrainConfig(str(dataset), str(tmp_path / "run"), model="slstm", **TINY)
    out = _unstarted(cfg)
    (out / f".last.pt.tmp-{_dead_pid()}-0123abcd").write_bytes(b"half a checkpoint")
    # other options: refused, with what differs
    with pytest.raises(RunError, match="stopped before its first checkpoint.*lr"):
        train(TrainConfig(str(dataset), cfg.out, model="slstm", **{**TINY, "lr": 5e-3}))
    with pytest.warns(RunWarning, match="starting it again from scratch"):
        r = train(cfg)
    assert r["global_step"] == 6 and _temps(out) == []
    ref = TrainConfig(str(dataset), str(tmp_path / "ref"), model="slstm", **TINY)
    train(ref)
    torch.testing.assert_close(
        load_checkpoint(out / "last.pt")["state_dict"],
        load_checkpoint(tmp_path / "ref" / "last.pt")["state_dict"],
        rtol=0,
        atol=0,
    )
    assert _log(out) == _log(tmp_path / "ref")


def test_resume_of_a_run_that_died_before_its_first_checkpoint(dataset, tmp_path, capsys):
    cfg = TrainConfig(str(dataset), str(tmp_path / "run"), model="slstm", **TINY)
    out = _unstarted(cfg)
    rc, err = _cli(capsys, "train", "--out", out, "--resume", "--no-progress")
    assert rc == 0 and "nothing to resume: starting it again from scratch" in err
    steps = [r["step"] for r in _log(out) if r["kind"] == "train"]
    assert steps == [str(i) for i in range(1, 7)]
    # an empty directory (nothing of a run at all) is still nothing to resume
    (tmp_path / "empty").mkdir()
    rc, err = _cli(capsys, "train", "--out", tmp_path / "empty", "--resume")
    assert rc == 2 and "nothing to resume" in err


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _log(run: Path) -> list:
    with open(run / "log.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k not in ("time", "samples_per_s")} for r in csv.DictReader(f)]


# ---------------------------------------------------------------------------------------- log.csv on resume


def test_log_has_no_repeated_rows_after_a_kill_and_resume(dataset, tmp_path):
    """Killed before step 6, its last checkpoint at step 5; rows after it (one whole, one cut by the kill) are
    dropped on resume, and the log equals an uninterrupted run's."""
    cfg = TrainConfig(str(dataset), str(tmp_path / "b"), model="slstm", **{**TINY, "checkpoint_every": 2})
    p = _python(
        KILLER,
        f"""
        from pip_native import training as T
        real, calls = T.train_step, []
        def step(*a, **k):
            calls.append(1)
            if len(calls) == 6:
                die()
            return real(*a, **k)
        T.train_step = step
        T.train(T.TrainConfig(**{cfg.__dict__!r}))
        """,
    )
    assert p.returncode == -signal.SIGKILL, p.stderr[-2000:]
    assert load_checkpoint(tmp_path / "b" / "last.pt")["state"]["global_step"] == 5
    # a row cut by a kill and one written after the checkpoint
    with open(tmp_path / "b" / "log.csv", "a") as f:
        f.write("1.0,2,6,nll,train,0.5,1,0.001,,,,,,\n1.0,2,7,nl")
    train(cfg, resume=True)
    a = TrainConfig(str(dataset), str(tmp_path / "a"), model="slstm", **{**TINY, "checkpoint_every": 2})
    train(a)
    la, lb = _log(tmp_path / "a"), _log(tmp_path / "b")
    assert la == lb
    steps = [(r["kind"], r["step"]) for r in lb]
    assert len(steps) == len(set(steps)) == 6 + 2


def test_log_is_rewritten_by_step_for_a_checkpoint_without_a_row_count(dataset, tmp_path):
    cfg = TrainConfig(str(dataset), str(tmp_path / "b"), model="slstm", **TINY)
    train(cfg, stop_after_steps=2)
    ck = load_checkpoint(tmp_path / "b" / "last.pt")
    del ck["state"]["log_rows"]  # as written before rows were counted
    save_atomic(ck, tmp_path / "b" / "last.pt")
    with open(tmp_path / "b" / "log.csv", "a") as f:
        f.write("1.0,1,3,mse,train,0.5,1,0.001,,,,,,\n")
    train(cfg, resume=True)
    train(TrainConfig(str(dataset), str(tmp_path / "a"), model="slstm", **TINY))
    assert _log(tmp_path / "a") == _log(tmp_path / "b")


# ------------------------------------------------------------------------------ no validation split: loudly


def test_training_without_a_validation_split_says_so(tmp_path, tracks, capsys):
    data = tmp_path / "noval"
    preprocess(tracks, data, split=(80, 0, 20), progress=False)
    cfg = TrainConfig(str(data), str(tmp_path / "run"), model="slstm", **TINY)
    with pytest.warns(RunWarning, match="no validation samples: best.pt is the last epoch's weights"):
        r = train(cfg)
    assert r["best"].startswith("last")
    notes = json.loads((tmp_path / "run" / "config.json").read_text())["notes"]
    assert any("no validation samples" in n for n in notes)
    best, last = load_checkpoint(tmp_path / "run" / "best.pt"), load_checkpoint(tmp_path / "run" / "last.pt")
    torch.testing.assert_close(best["state_dict"], last["state_dict"], rtol=0, atol=0)
    rc = cli.main(
        [
            "train",
            "--data",
            str(data),
            "--out",
            str(tmp_path / "cli"),
            "--model",
            "slstm",
            "--epochs-mse",
            "1",
            "--epochs-nll",
            "0",
            "--max-batches",
            "1",
            "--batch-size",
            "4",
            "--threads",
            "1",
            "--no-progress",
        ]
    )
    out, err = capsys.readouterr()
    assert rc == 0 and "pip-native train: warning:" in err and "no validation samples" in err
    assert "= last: no validation split" in out
