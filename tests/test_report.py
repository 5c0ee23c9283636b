"""The speed/accuracy report (experiments/report/): a smoke-size run writes report.md
naming the machine, its PNG and CSV files exist, and the CSV numbers are the numbers in
the markdown tables; plus the pieces (Pareto front, tolerance pick, section runner)
against hand-made truth."""

from __future__ import annotations

import csv
import os
import platform
import re

import pytest

from experiments.report import _common as rc
from experiments.report._pareto import configs_for, pareto_front, tolerance_pick


@pytest.fixture(scope="module")
def smoke_report(tmp_path_factory):
    from experiments.report import run_report

    out = str(tmp_path_factory.mktemp("report"))
    logs = []
    result = run_report(out, mode="smoke", log=logs.append)
    return out, result, logs


def _read(path):
    with open(path) as f:
        return f.read()


def _markdown_tables(text):
    """{table name: (header, rows)} for every "Table `name`" block."""
    tables = {}
    lines = text.splitlines()
    for i, line in enumerate(lines):
        m = re.match(r"Table `([^`]+)`", line)
        if not m:
            continue
        j = i + 1
        while not lines[j].startswith("|"):
            j += 1
        header = [c.strip() for c in lines[j].strip("|").split("|")]
        rows = []
        j += 2
        while j < len(lines) and lines[j].startswith("|"):
            rows.append([c.strip() for c in lines[j].strip().strip("|").split("|")])
            j += 1
        tables[m.group(1)] = (header, rows)
    return tables


def test_report_names_machine_and_files_exist(smoke_report):
    out, result, _ = smoke_report
    path = os.path.join(out, "report.md")
    assert result["path"] == path and os.path.isfile(path)
    text = _read(path)
    assert platform.platform() in text
    assert f"CPU count: {os.cpu_count()}" in text
    assert "## Headline figures" in text
    for title in ("1. Error against frame time", "1b. Error against frame time",
                  "2. Error against fitting wall time",
                  "3. Error against VLM size", "4. The seed's tables", "5. Stability map"):
        assert f"## {title}" in text
    pngs = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", text)
    csvs = re.findall(r"\]\(([^)]+\.csv)\)", text)
    assert pngs and csvs
    for f in pngs + csvs:
        assert os.path.isfile(os.path.join(out, f)), f
        assert os.path.getsize(os.path.join(out, f)) > 0
    # the sections that only need the core always run
    assert result["sections"]["size"].not_run is None
    assert result["sections"]["pareto"].not_run is None
    assert result["sections"]["pareto_large"].not_run is None
    # every section either ran or says why not, and a section that failed is a failure of
    # this test (the report writes "failed: ..." rather than crashing)
    for name, sec in result["sections"].items():
        assert sec.not_run is None or f"not run: {sec.not_run}" in text, name
        assert sec.not_run is None or not sec.not_run.startswith("failed"), (name, sec.not_run)


def test_csv_numbers_match_markdown(smoke_report):
    out, result, _ = smoke_report
    text = _read(os.path.join(out, "report.md"))
    tables = _markdown_tables(text)
    assert "pareto_cornell" in tables and "size_cornell" in tables
    for name, (header, rows) in tables.items():
        with open(os.path.join(out, f"{name}.csv"), newline="") as f:
            data = list(csv.reader(f))
        assert data[0] == header, name
        assert len(data) - 1 == len(rows), name
        for got, want in zip(rows, data[1:]):
            want = [c.replace("|", "/") for c in want]
            assert got == want, name
        # and they are the section's own rows
        sec_rows = next(r.tables[name] for r in result["sections"].values() if name in r.tables)
        for row, csv_row in zip(sec_rows, data[1:]):
            for col, cell in zip(header, csv_row):
                v = row.get(col)
                if isinstance(v, float) and cell not in ("nan", "inf", "-inf"):
                    assert float(cell) == pytest.approx(v, rel=1e-3, abs=1e-12), (name, col)


# tables whose rows shade nothing (grid build times): their `model` cell says so
UNSHADED_TABLES = {"seed_table_5_2_grid_build"}


def _check_model_columns(name, header, rows):
    """Every table has a `model` column naming a shading model in every row (a known
    name: `vlmfit.shading_model(name).name == name`), and any other `*_model` column
    (`gl_model`, `jax_model`, `fit_model`) holds known names or nothing."""
    import vlmfit

    assert "model" in header, f"table {name} has no model column: {header}"
    cols = [i for i, c in enumerate(header) if c == "model" or c.endswith("_model")]
    for row in rows:
        for i in cols:
            cell = row[i]
            if header[i] != "model" and cell == "":
                continue  # that part of the row did not run (e.g. no GL frame)
            if name in UNSHADED_TABLES and header[i] == "model":
                assert cell == rc.NOT_SHADED, (name, cell)
                continue
            try:
                known = vlmfit.shading_model(cell).name
            except vlmfit.VlmfitError:
                known = None
            assert known == cell, f"table {name}, column {header[i]}: {cell!r} is not a " \
                                  "shading model's name"


def test_every_table_names_its_shading_model(smoke_report):
    """Every table of the report (its markdown, its CSVs, fit_solvers' own CSVs) names
    the shading model of each row, and the sections' rows say the model that shaded
    them: the pareto rows both the seed's and the report's model, the size and
    stability rows the report's (the fitting pipeline's)."""
    from experiments.report._cornell import report_model

    out, result, _ = smoke_report
    tables = _markdown_tables(_read(os.path.join(out, "report.md")))
    assert {"pareto_cornell", "pareto_large", "size_cornell", "solvers", "stability"} \
        <= set(tables)
    for name, (header, rows) in tables.items():
        _check_model_columns(name, header, rows)
    csvs = [os.path.join(d, f) for d, _, files in os.walk(out) for f in files
            if f.endswith(".csv")]
    assert len(csvs) >= len(tables)
    for path in csvs:
        with open(path, newline="") as f:
            header, *rows = list(csv.reader(f))
        _check_model_columns(os.path.splitext(os.path.basename(path))[0], header, rows)
    secs = result["sections"]
    used = report_model().name
    assert {r["model"] for r in secs["pareto"].tables["pareto_cornell"]} == {used, "seed"}
    assert {r["model"] for r in secs["size"].tables["size_cornell"]} == {used}
    assert {r["model"] for r in secs["stability"].tables["stability"]} == {used}
    assert {r["model"] for r in secs["pareto_large"].tables["pareto_large"]} == {"seed"}
    # the prose and the headline name them too
    assert f"{used} model" in result["headline"]["smallest_vlm"]
    text = _read(os.path.join(out, "report.md"))
    assert f"Held-out errors shaded with the `{used}` model" in text


def test_headline_comes_from_tables(smoke_report):
    out, result, _ = smoke_report
    h = result["headline"]
    assert "smallest_vlm" in h
    size_rows = result["sections"]["size"].tables["size_cornell"]
    best = min(r["unfitted_error"] for r in size_rows)
    if "fitted_error" not in str(size_rows):
        assert f"{best:.4f}" in h["smallest_vlm"]
    text = _read(os.path.join(out, "report.md"))
    assert h["smallest_vlm"] in text


def test_pareto_front_and_pick():
    pts = [(1.0, 0.5), (2.0, 0.4), (1.5, 0.6), (3.0, 0.4), (4.0, 0.1), (0.5, 0.9)]
    assert pareto_front(pts) == [5, 0, 1, 4]
    rows = [{"error": e, "t": t} for t, e in pts]
    assert tolerance_pick(rows, 0.45, "t") == {"error": 0.4, "t": 2.0}
    assert tolerance_pick(rows, 0.05, "t") is None


def test_section_runner_reports_instead_of_crashing():
    def missing():
        raise rc.NotRun("needs X")

    def imp():
        import not_a_module_xyz  # noqa: F401

    def broken():
        raise ValueError("bad")

    assert rc.run_section("a", missing, log=lambda *a: None).not_run == "needs X"
    assert rc.run_section("b", imp, log=lambda *a: None).not_run == \
        "missing dependency: not_a_module_xyz"
    r = rc.run_section("c", broken, log=lambda *a: None)
    assert r.not_run == "failed: ValueError: bad"


def test_section_runner_raises_on_the_projects_own_broken_imports():
    """A module of the project that does not exist, or a name it does not have, is a bug:
    it raises instead of reading as a missing dependency."""
    def own_module():
        import experiments.no_such_module  # noqa: F401

    def own_name():
        from optim import no_such_name  # noqa: F401

    with pytest.raises(ModuleNotFoundError, match="experiments.no_such_module"):
        rc.run_section("d", own_module, log=lambda *a: None)
    with pytest.raises(ImportError, match="no_such_name"):
        rc.run_section("e", own_name, log=lambda *a: None)


def test_timing_median_and_spread():
    t = rc.Timing((1.0, 2.0, 3.0, 4.0, 100.0))
    assert t.median == 3.0
    assert t.spread == pytest.approx((4.0 - 2.0) / 2)
    assert rc.Timing((5.0,)).spread == 0.0
    assert rc.fmt(0.000123456) == "0.0001235" and rc.fmt(3) == "3" and rc.fmt(True) == "True"


def test_cli_report_runs_the_report(tmp_path, capfd):
    """`vlmfit report --smoke --only seed` runs that section of the report (its table and
    chart are written; the other sections say why they did not run) and prints the
    headline that report.json records."""
    import json

    from app.cli import main
    from app.commands.report import SECTIONS
    from experiments.report import SECTION_ORDER

    assert SECTIONS == SECTION_ORDER
    out = tmp_path / "rep"
    assert main(["report", "--smoke", "--only", "seed", "--out", str(out)]) == 0
    printed = capfd.readouterr().out
    with open(out / "report.json") as f:
        meta = json.load(f)
    assert meta["mode"] == "smoke"
    assert meta["sections"]["seed"]["not_run"] is None
    assert meta["sections"]["seed"]["tables"] and meta["sections"]["seed"]["figures"]
    for name in ("pareto", "solvers", "size", "stability"):
        assert meta["sections"][name]["not_run"].startswith("not selected")
    for table in meta["sections"]["seed"]["tables"]:
        assert (out / f"{table}.csv").is_file()
    for key, value in meta["headline"].items():
        if not key.endswith(("_label", "_kind")):
            assert f"{key}: " in printed
    text = _read(out / "report.md")
    assert "**not run: not selected (--only)**" in text


def test_large_scene_front(smoke_report):
    """The large-scene section (the Cornell box stands in at the smoke size): a dense and
    a grid configuration per VLM, the front marked among them, the grid's energy loss in
    [0, 1], and its capacity-"all" grid at a range covering the box reproduces the dense
    error (the grid path loses nothing when every face is a candidate)."""
    _, result, _ = smoke_report
    rows = result["sections"]["pareto_large"].tables["pareto_large"]
    assert {r["grid"] for r in rows} >= {"none", "4x4x4"}
    fronts = [r["front_jax"] for r in rows]
    assert any(fronts)
    best = min(rows, key=lambda r: r["error"])
    assert best["front_jax"]  # the most accurate point is on the front
    by_vlm = {}
    for r in rows:
        by_vlm.setdefault(r["vlm"], {})[r["grid"]] = r
    for label, cfgs in by_vlm.items():
        assert "none" in cfgs, label
        for g, r in cfgs.items():
            assert 0.0 <= r["energy_loss"] <= 1.0
            if g != "none" and r["capacity"] == r["faces"]:
                assert r["error"] == pytest.approx(cfgs["none"]["error"], rel=2e-3, abs=1e-4)


def test_grid_configs_for():
    class V:
        def __init__(self, n):
            self.num_faces = n

    small, big = V(64), V(544)
    got_small = configs_for(small, 544, "quick")
    got_big = configs_for(big, 544, "quick")
    assert all(c[1] < 64 for c in got_small)  # no capacity >= faces, no "all"
    assert ((4, 4, 4), 544, 64.0) in got_big  # "all" = every face, largest VLM only
    assert any(c[1] >= 256 and c[2] >= 16.0 for c in got_big)


def test_large_size_curve_section(smoke_report):
    """Section 3b at the smoke size (the Cornell box stands in for Sponza): one row per
    budget with exactly that many faces, unfitted and fitted held-out errors that are the
    relative L2 a VLM can have (finite, positive), the fit's pixels and steps as asked,
    its chart and CSV written, and its headline naming every row's errors."""
    from experiments.report import _size_large as sl

    out, result, _ = smoke_report
    sec = result["sections"]["size_large"]
    assert sec.not_run is None
    rows = sec.tables["size_large"]
    cfg = sl.CONFIG["smoke"]
    assert [r["budget"] for r in rows] == list(cfg["sizes"])
    for r in rows:
        assert r["faces"] == r["budget"]
        for key in ("unfitted_error", "fitted_error"):
            assert 0.0 < r[key] < 10.0, (key, r)
        assert r["pixels_per_view"] >= sl.MIN_PIXELS
        assert r["fit_steps"] == cfg["steps"] and r["fit_status"] in ("max_steps",
                                                                      "converged")
        assert r["total_s"] >= r["fit_s"] > 0.0
        assert f"{r['unfitted_error']:.3f} -> {r['fitted_error']:.3f}" in \
            result["headline"]["large_scene_size_curve"]
    assert sec.figures == ["size_large.png"]
    assert os.path.getsize(os.path.join(out, "size_large.png")) > 0
    assert os.path.isfile(os.path.join(out, "size_large.csv"))
    text = _read(os.path.join(out, "report.md"))
    assert "## 3b. Error against VLM size on a large scene" in text
    assert "Large scene, error against VLM size:" in text


def test_size_curve_pixels_follow_the_preflight():
    """The fit's pixels per view: the command's default when it fits, halved until the
    memory preflight accepts it (the largest such, from the preflight's own estimate),
    and no fit with the preflight's reason when even the floor does not fit."""
    import dataclasses
    import math

    import optim
    import vlmfit
    from experiments.report import _size_large as sl

    cam = vlmfit.Camera((0.0, 1.0, 0.0), (1.0, 1.0, 0.0), (0.0, 1.0, 0.0),
                        math.radians(60.0), 128, 72)
    light = vlmfit.PointLight((0.0, 2.0, 0.0), (1.0, 1.0, 1.0))
    views = [vlmfit.View(cam, (light,))] * 4
    s = optim.FitSettings(solver="lbfgs", model="real")

    def need(px):
        return optim.preflight_generate(views, 16000, dataclasses.replace(s, pixels=px),
                                        available=1 << 50).total

    px, est, reason = sl.fit_pixels(views, 16000, s, available=1 << 50)
    assert (px, reason) == (s.pixels, None) and est.total == need(s.pixels)
    # room for 64 pixels per view but not for 128
    avail = int((need(64) + need(128)) / 2 / optim._memory.HEADROOM)
    px, est, reason = sl.fit_pixels(views, 16000, s, available=avail)
    assert px == 64 and reason is None and est.receivers == 4 * 64
    px, est, reason = sl.fit_pixels(views, 16000, s, available=1 << 20)
    assert px is None and est is None
    assert "this fit needs about" in reason and f"{sl.MIN_PIXELS} pixels" in reason


def test_size_curve_uses_the_generate_defaults():
    """The size curve's settings (the library's defaults) are `vlmfit generate`'s: the
    large model above the command's large-scene size, the shadowed model below it, the
    ridge towards the start colours on both, the command's steps, pixels, solver and
    samples, and every other setting the command builds from its parser's defaults."""
    import types

    import optim
    from app.cli import build_parser
    from experiments.report import _size_large as sl

    args = build_parser().parse_args(["generate", "--views", "v", "--budget", "1",
                                      "--out", "o"])
    big = types.SimpleNamespace(num_triangles=optim.LARGE_SCENE_TRIANGLES + 1)
    small = types.SimpleNamespace(num_triangles=34)
    s, hspp = sl.generate_settings(big, "big.obj")
    assert s.model == optim.LARGE_SCENE_MODEL.name == "large"
    assert not s.priors.ridge_gain
    assert (s.steps, s.pixels, s.solver, s.spp) == (args.steps, args.pixels, args.solver,
                                                    args.spp)
    assert hspp >= s.spp
    assert hspp == optim.heldout_samples(args.spp, args.heldout_spp)
    s, _ = sl.generate_settings(small, "cornell")
    assert s.model == "shadowed" and not s.priors.ridge_gain
    # the whole settings object, as the command builds it from the same defaults
    from app.commands.fit import fit_settings
    from app.commands.generate import resolve_model

    for scene in (big, small):
        cli = build_parser().parse_args(["generate", "--views", "v", "--budget", "1",
                                         "--out", "o"])
        resolve_model(cli, scene)
        assert sl.generate_settings(scene, "x")[0] == fit_settings(cli)


def test_sponza_size_curve_script_without_sponza(tmp_path, monkeypatch, capsys):
    """`python -m experiments.report.sponza_size_curve` (the section's entry point) without the
    scenes says so in one line, exit status 2, and writes no table."""
    from experiments.report.sponza_size_curve import main

    monkeypatch.setenv("VLMFIT_SCENES", str(tmp_path / "no-scenes"))
    out = tmp_path / "curve"
    assert main(["--out", str(out), "--sizes", "100"]) == 2
    printed = capsys.readouterr().out.strip().splitlines()
    assert len(printed) == 1 and printed[0].startswith("sponza_size_curve: not run: Sponza is "
                                                       "missing")
    assert not (out / "size_large.csv").exists()
