"""The console script as a user meets it: help, the demo, one-line errors."""

import os
import subprocess
import sys

import numpy as np
import pytest

import vlmfit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=timeout)


def test_help_lists_commands_without_loading_the_wings():
    """`vlmfit --help` (and every command's parser) loads neither the renderer, the fitter
    nor the experiments."""
    code = ("import sys\nfrom app.cli import main\ntry:\n    main(['--help'])\n"
            "except SystemExit:\n    pass\n"
            "print('LOADED', *sorted(m for m in sys.modules if m.split('.')[0] in "
            "('moderngl', 'render', 'optim', 'experiments')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "usage: vlmfit" in r.stdout
    assert r.stdout.split("LOADED")[-1].split() == [], r.stdout
    from app.cli import COMMANDS

    r = run_cli("--help")
    assert r.returncode == 0
    for name in COMMANDS:
        assert name in r.stdout


def test_solver_choices_are_optim_solvers():
    """The command line's solver list (kept out of optim so that --help stays light) is
    optim's."""
    import optim
    from app.cli import build_parser
    from app.commands.fit import SOLVERS

    assert SOLVERS == optim.SOLVERS
    for cmd in (["fit", "--vlm", "v", "--views", "w", "--out", "o"], ["demo"]):
        for s in optim.SOLVERS:
            assert build_parser().parse_args([*cmd, "--solver", s]).solver == s


def test_every_command_has_help(capsys):
    from app.cli import COMMANDS, main

    for name in COMMANDS:
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0, name
        assert "usage: vlmfit " + name in capsys.readouterr().out


def _one_line_error(r):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    return lines[0]


def test_render_bad_inputs(tmp_path):
    out = str(tmp_path / "x.exr")
    assert "not found" in _one_line_error(run_cli("render", "--vlm", "nope.ply", "--out", out))
    assert "not found" in _one_line_error(run_cli("render", "--scene", "nope.obj", "--out", out))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert "malformed JSON" in _one_line_error(run_cli("render", "--view", str(bad),
                                                       "--out", out))
    ply = tmp_path / "ids.ply"
    vlm = vlmfit.VLM(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0]], faces=[[0, 1, 2]],
                     colors=[[1, 1, 1]], ids=[42])
    vlmfit.save_vlm(vlm, str(ply))
    assert "out of range" in _one_line_error(run_cli("render", "--vlm", str(ply), "--out", out))
    assert not os.path.exists(out)


def test_render_writes_exr_and_png(tmp_path):
    view = tmp_path / "view.json"
    scene = vlmfit.load_scene("cornell", width=24, height=16)
    vlmfit.save_views([vlmfit.scene_view(scene)], str(view))
    out = str(tmp_path / "frame.exr")
    r = run_cli("render", "--view", str(view), "--out", out, "--indirect-only")
    assert r.returncode == 0, r.stderr
    img = vlmfit.read_image(out)
    assert img.shape == (16, 24, 3) and img.max() > 0
    assert os.path.exists(out[:-4] + ".png")
    ref = vlmfit.render_view(scene, vlmfit.cornell_vlm(scene), scene.camera,
                             indirect_only=True, model="shadowed").indirect
    np.testing.assert_allclose(img, ref, rtol=1e-5, atol=1e-7)


@pytest.mark.slow
def test_demo_runs(tmp_path):
    """The main job end to end: the fitted VLM beats the generated start on every
    held-out view (camera, light, both), as `summary.json` records it, and the files the
    summary lists are there."""
    import json

    r = run_cli("demo", "--out", str(tmp_path), timeout=1200)
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "summary.json") as f:
        summary = json.load(f)
    rows = summary["heldout"]
    assert len(rows) == 3
    for row in rows:
        assert row["fit_rel_l2"] < row["start_rel_l2"], row
        assert row["fit_psnr"] > row["start_psnr"], row
    assert max(r["fit_rel_l2"] for r in rows) < max(r["start_rel_l2"] for r in rows)
    for name in ("vlm.ply", "start.ply", "loss.png", "target_0.exr", "fit_2.png"):
        assert name in summary["files"] and os.path.exists(tmp_path / name), name
    fitted = vlmfit.load_vlm(str(tmp_path / "vlm.ply"))
    assert fitted.num_faces == summary["faces"]


def test_compiled_kernels_kept_between_runs(tmp_path):
    """The command line keeps XLA executables on disk: a first grid render writes cache
    entries, a second one finds them all (writes none) and gives the same image."""
    view = tmp_path / "view.json"
    scene = vlmfit.load_scene("cornell", width=16, height=12)
    vlmfit.save_views([vlmfit.scene_view(scene)], str(view))
    cache = tmp_path / "xla"
    env = dict(os.environ, VLMFIT_XLA_CACHE=str(cache))
    images = []
    entries = []
    for i in range(2):
        out = str(tmp_path / f"frame{i}.exr")
        r = subprocess.run([sys.executable, "-m", "app", "render", "--view", str(view),
                            "--out", out, "--indirect-only", "--grid", "6", "5", "4",
                            "--capacity", "8"], capture_output=True, text=True, cwd=ROOT,
                           env=env, timeout=300)
        assert r.returncode == 0, r.stderr
        images.append(vlmfit.read_image(out))
        entries.append(sorted(os.listdir(cache)))
    assert len(entries[0]) > 5
    assert entries[1] == entries[0]
    np.testing.assert_array_equal(images[0], images[1])


def test_cache_folder_setting(tmp_path, monkeypatch):
    from app.cli import build_parser
    from vlmfit._xla_cache import default_cache_dir

    for off in ("off", "0", "", "None"):
        monkeypatch.setenv("VLMFIT_XLA_CACHE", off)
        assert default_cache_dir() is None
    monkeypatch.setenv("VLMFIT_XLA_CACHE", str(tmp_path / "c"))
    assert default_cache_dir() == str(tmp_path / "c")
    monkeypatch.delenv("VLMFIT_XLA_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == os.path.join(str(tmp_path), "vlmfit", "xla")
    # the report times first compilations: it keeps no cache; the other commands do
    parser = build_parser()
    assert parser.parse_args(["report", "--out", "x"]).xla_cache is False
    assert getattr(parser.parse_args(["render", "--out", "x.exr"]), "xla_cache", True)


def test_cache_folder_that_cannot_be_made_only_warns(tmp_path):
    import jax

    from vlmfit import enable_compilation_cache

    if jax.config.jax_compilation_cache_dir:
        pytest.skip("this process already has a compilation cache")
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    with pytest.warns(UserWarning, match="no XLA compilation cache"):
        assert enable_compilation_cache(str(blocker / "xla")) is None
    assert not jax.config.jax_compilation_cache_dir


def test_cache_enabled_after_other_compilations(tmp_path):
    """A script that turns the cache on after JAX has compiled something still keeps the
    later compilations (a fresh process: the setting is global)."""
    cache = tmp_path / "xla"
    code = ("import os, jax, jax.numpy as jnp, vlmfit; "
            "jax.jit(lambda x: x + 1)(jnp.ones(3)).block_until_ready(); "
            f"print(vlmfit.enable_compilation_cache({str(cache)!r})); "
            "jax.jit(lambda x: x * 3 - 2)(jnp.ones(5)).block_until_ready(); "
            f"print(len(os.listdir({str(cache)!r})))")
    env = dict(os.environ)
    env.pop("VLMFIT_XLA_CACHE", None)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=ROOT, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    path, count = r.stdout.split()
    assert path == str(cache) and int(count) >= 1
