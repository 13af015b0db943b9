"""The main job: `pip-native demo --quick` end to end, and the README's two commands. Needs the sim extra."""

import json
import re
import shlex
from pathlib import Path

import pytest

from pip_native import cli

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands():
    text = (ROOT / "README.md").read_text()
    section = text.split("## The two commands", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 2, "the README's two-commands section must hold exactly two bash blocks"
    return [b.strip() for b in blocks]


def test_readme_commands_are_what_ci_and_this_test_run():
    main_cmd, test_cmd = _readme_commands()
    ci = [line for line in (ROOT / ".ci" / "run").read_text().splitlines() if line and not line.startswith("#")]
    assert ci[-1] == test_cmd
    # the main command installs the package with its simulation extra and runs the demo this file tests
    steps = [shlex.split(s) for s in main_cmd.split("&&")]
    demo = steps[-1]
    assert demo[0].endswith("pip-native") and demo[1] == "demo" and "--out" in demo
    assert any("install" in s and any(".[sim" in a for a in s) for s in steps)


@pytest.fixture(scope="module")
def quick_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "report"
    assert cli.main(["demo", "--out", str(out), "--quick", "--no-progress"]) == 0
    return out


def _md_tables(text: str) -> dict:
    """{title line before a table: {model: [values]}} of the report's markdown tables."""
    tables, title, rows = {}, None, None
    for line in text.splitlines():
        if line.startswith("| model |"):
            rows = {}
            tables[title] = rows
        elif line.startswith("|---"):
            continue
        elif line.startswith("| ") and rows is not None:
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = [tuple(float(x) for x in c.split(" ± ")) for c in cells[1:]]
        else:
            rows = None
            if line.strip():
                title = line.strip()
    return tables


def test_quick_demo_writes_every_report_file(quick_demo):
    summary = json.loads((quick_demo / "summary.json").read_text())
    for name in summary["files"]:
        p = quick_demo / name
        assert p.is_file() and p.stat().st_size > 0, name
    report = (quick_demo / "report.md").read_text()
    for name in summary["files"]:
        if name.endswith((".png", ".gif")):
            assert f"]({name})" in report, f"{name} is not embedded in report.md"
    assert (quick_demo / "rmse_horizon.png").read_bytes()[:4] == b"\x89PNG"
    assert summary["plans"] and all(p["candidates"] > 0 for p in summary["plans"])


def test_quick_demo_report_numbers_match_the_json(quick_demo):
    results = json.loads((quick_demo / "results.json").read_text())["metrics"]
    tables = _md_tables((quick_demo / "report.md").read_text())
    assert set(tables) == {"RMSE (m)", "NLL (nats, per m^2)"}
    for title, key in (("RMSE (m)", "rmse"), ("NLL (nats, per m^2)", "nll")):
        assert set(tables[title]) == set(results)
        for model, values in tables[title].items():  # value ± half the 95 % interval's width
            r = results[model]
            assert values == [(round(v, 2), round((hi - lo) / 2, 2)) for v, (lo, hi) in zip(r[key], r[f"{key}_ci"])], (
                title,
                model,
            )
            assert all(lo <= v <= hi for v, (lo, hi) in zip(r[key], r[f"{key}_ci"]))
    summary = json.loads((quick_demo / "summary.json").read_text())
    report = (quick_demo / "report.md").read_text()
    for p in summary["plans"]:
        plan = json.loads((quick_demo / p["files"][0]).read_text())
        assert plan["choice"] == p["choice"]
        assert f"chosen #{p['choice']}" in report and f"{p['candidates']} candidates kept" in report
        assert len(plan["candidates"]) == p["candidates"]


def test_quick_demo_times_every_stage(quick_demo, capsys):
    summary = json.loads((quick_demo / "summary.json").read_text())
    st = summary["stages"]
    models = ["CV"] + [m for m in summary["models"] if m != "CV"]
    assert list(st) == [
        "simulate_s",
        "preprocess_s",
        *[f"evaluate_{m}_s" for m in models],
        "figures_s",
        "plan_merge_s",
        "gif_s",
        "total_s",
    ]
    assert all(v >= 0 for v in st.values()) and sum(v for k, v in st.items() if k != "total_s") <= st["total_s"]
    assert f"{st['total_s']:.0f} s in all: simulate {st['simulate_s']:.1f} s" in (quick_demo / "report.md").read_text()
    assert summary["evaluated"]["vehicles"] > 1 and not summary["full"]


def test_quick_demo_scenes_show_their_kind_and_cycles_are_timed_after_a_warm_up(quick_demo):
    summary = json.loads((quick_demo / "summary.json").read_text())
    report = (quick_demo / "report.md").read_text()
    for p in summary["plans"]:
        plan = json.loads((quick_demo / p["files"][0]).read_text())
        chosen = plan["candidates"][p["choice"]]
        if p["kind"] == "merge" and p["shows"]:  # a merge out of the ramp: the chosen plan changes lane
            assert chosen["lane_offset"] != 0
        cycle = p["cycle"]
        assert cycle["warm_up"] and cycle["cycles"] >= 3 and cycle["min_ms"] <= cycle["median_ms"] <= cycle["max_ms"]
        assert f"cycle {cycle['median_ms']:.0f} ms (median of {cycle['cycles']} cycles after a warm-up call" in report
        assert p["risk_label"] in report and "no collision" not in report
    assert "the candidate plan orange" in report and "the ego a red box" in report


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


def test_demo_refuses_bad_arguments(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert cli.main(["demo", "--out", str(f), "--quick"]) == 2
    assert _one_line(capsys.readouterr().err).startswith("pip-native demo: error: ")
    for bad in (["--minutes", "0"], ["--quick", "--full"], ["--threads", "0"], ["--seed", "-1"]):
        with pytest.raises(SystemExit, match="2"):  # an argparse error: one line, exit 2
            cli.main(["demo", "--out", str(tmp_path / "d"), *bad])
        assert _one_line(capsys.readouterr().err).startswith("pip-native demo: error: argument ")
    with pytest.raises(SystemExit, match="2"):  # an unknown option: the top-level parser's one line
        cli.main(["demo", "--out", str(tmp_path / "d"), "--frobnicate"])
    assert (
        _one_line(capsys.readouterr().err)
        == "pip-native: error: unrecognized arguments: --frobnicate (see pip-native --help)"
    )
    assert not (tmp_path / "d").exists()


def test_interrupted_demo_is_one_line(tmp_path, monkeypatch, capsys):
    import pip_native.showcase as demo

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(demo, "run_demo", interrupted)
    assert cli.main(["demo", "--out", str(tmp_path / "d"), "--quick"]) == 130
    assert _one_line(capsys.readouterr().err) == "pip-native demo: interrupted"


def test_demo_without_the_sim_extra_is_one_line(tmp_path):
    """SUMO's Python packages hidden and no SUMO binary on PATH: one line naming the extra, exit 2."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "for m in ('sumo', 'sumolib', 'libsumo', 'traci'): sys.modules[m] = None\n"
        "from pip_native import cli\n"
        f"sys.exit(cli.main(['demo', '--out', {str(tmp_path / 'd')!r}, '--quick', '--no-progress']))\n"
    )
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("SUMO_HOME",)}
    env["PATH"] = "/nonexistent"
    run = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 2, run.stderr
    line = _one_line(run.stderr)
    assert line.startswith("pip-native demo: error: ") and "pip_native[sim]" in line, line


def test_readme_python_example_runs(ds_path, tmp_path, monkeypatch):
    """The README's Python API block, on the test dataset instead of demo/data."""
    text = (ROOT / "README.md").read_text()
    block = text.split("## Python API", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
    assert 'PiPDataset("demo/data"' in block
    code = block.replace('"demo/data", "test"', f'{str(ds_path)!r}, "all"')
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    assert (tmp_path / "what_if.png").is_file()


def test_demo_help_gives_the_scene_tries_and_timed_cycles_of_both_runs():
    from pip_native import showcase
    from pip_native.commands.demo import EPILOG

    text = " ".join(EPILOG.split())
    assert f"up to {showcase.SCENE_TRIES} (--quick: {showcase.QUICK_SCENE_TRIES}) of its kind" in text
    assert f"the median of {showcase.TIMED_CYCLES} (--quick: {showcase.QUICK_TIMED_CYCLES}) cycles" in text
