"""Scale-out: a fit and a render over a device mesh agree with one device.

Several host devices come from `XLA_FLAGS=--xla_force_host_platform_device_count=N`,
which must be set before JAX starts, so the comparisons run in subprocesses
(tests/_distributed_worker.py); several processes join through `jax.distributed` on
localhost with gloo CPU collectives."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

import vlmfit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RTOL = 1e-5


def _env(devices: int, **extra):
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    for key in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID"):
        env.pop(key, None)
    env.update({k: str(v) for k, v in extra.items()})
    return env


def _worker(mode, out, env):
    return subprocess.Popen([sys.executable, "-m", "tests._distributed_worker", mode, str(out)],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def _run(mode, out, devices, timeout=900):
    proc = _worker(mode, out, _env(devices))
    text, _ = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, text[-4000:]
    return np.load(out)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-30))


def _assert_close(z, name, keys):
    for key in keys:
        err = _rel(z[f"{name}_{key}"], z[f"plain_{key}"])
        assert err <= RTOL, f"{name} devices, {key}: relative difference {err:.2e}"


def test_loss_gradient_and_render_on_one_and_four_devices(tmp_path):
    z = _run("grad", tmp_path / "grad.npz", devices=4)
    assert int(z["all_devices"]) == 4
    _assert_close(z, "all", ["loss", "grad_positions", "grad_colors", "ata", "atb", "render"])
    assert float(z["plain_loss"]) > 0 and np.abs(z["plain_grad_positions"]).max() > 0
    if bool(z["kernel_built"]):
        inside, outside = z["custom_call"]
        assert inside, "the form factor's C++ kernel is not inside the shard_map"
        assert not outside, "the form factor's C++ kernel runs outside the shard_map"


@pytest.mark.slow
def test_ten_step_fit_on_one_and_four_devices(tmp_path):
    z = _run("compare", tmp_path / "fit.npz", devices=4)
    _assert_close(z, "all", ["loss", "grad_positions", "grad_colors", "fit_losses",
                             "fit_vertices", "fit_colors"])
    assert z["plain_fit_losses"][-1] < z["plain_fit_losses"][0]


def _launch(mode, out, processes, devices, port, **extra):
    return [_worker(mode, out, _env(devices, JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
                                    JAX_NUM_PROCESSES=processes, JAX_PROCESS_ID=k, **extra))
            for k in range(processes)]


@pytest.mark.slow
def test_two_processes_fit_the_same_vlm_as_one(tmp_path):
    ref = _run("plain", tmp_path / "plain.npz", devices=1)
    procs = _launch("sharded", tmp_path / "sharded.npz", 2, 2, _free_port())
    texts = [p.communicate(timeout=900)[0] for p in procs]
    for k, (p, text) in enumerate(zip(procs, texts)):
        assert p.returncode == 0, f"process {k}:\n{text[-4000:]}"
    z = np.load(tmp_path / "sharded.npz")
    assert int(z["processes"]) == 2 and int(z["devices"]) == 4
    for key in ("vertices", "colors", "losses"):
        err = _rel(z[key], ref[key])
        assert err <= RTOL, f"{key}: relative difference {err:.2e}"
    # host work: each process casts about half of the G-buffer rays, the indirect shadow
    # rays and the phase-1 shadow rays that one process casts (the faces' sample points,
    # `_lift_to_surface`, T x S rays, stay whole: every receiver's rays aim at every face)
    whole = {k[5:]: int(ref[k]) for k in ref.files if k.startswith("rays_")}
    shares = [np.load(tmp_path / f"rays_{k}.npz") for k in range(2)]
    table = {kind: (n, [int(s[f"rays_{kind}"]) if f"rays_{kind}" in s.files else 0
                        for s in shares]) for kind, n in whole.items()}
    (tmp_path / "rays.txt").write_text(repr(table))
    for kind in ("render_gbuffer", "vlm_occlusion", "shadow_ray_visibility"):
        n, parts = table[kind]
        assert sum(parts) >= n and all(0.35 * n <= p <= 0.65 * n for p in parts), \
            f"{kind}: 1 process {n} rays, 2 processes {parts}"
    total = sum(n for n, _ in table.values())
    assert all(0.35 * total <= sum(p[k] for _, p in table.values()) <= 0.6 * total
               for k in range(2)), table
    # only process 0 writes checkpoints
    assert (tmp_path / "checkpoint_0.npz").is_file()
    assert not (tmp_path / "checkpoint_1.npz").exists()


@pytest.mark.slow
def test_a_dead_process_stops_the_others_with_an_error(tmp_path):
    procs = _launch("die", tmp_path / "die.npz", 2, 1, _free_port(),
                    VLMFIT_DISTRIBUTED_TIMEOUT=10)
    t0 = time.monotonic()
    text0 = procs[0].communicate(timeout=300)[0]
    waited = time.monotonic() - t0
    procs[1].communicate(timeout=60)
    assert procs[1].returncode == 3
    assert procs[0].returncode == vlmfit.internal.LOST_PROCESS_STATUS, text0[-4000:]
    errors = [line for line in text0.splitlines() if line.startswith("error:")]
    assert errors == [errors[-1]] and errors[0].startswith("error: lost process 1 of 2 "), \
        text0[-4000:]
    assert text0.rstrip().endswith(errors[0]), text0[-4000:]
    assert "Traceback" not in text0 and "another task died" not in text0, text0[-4000:]
    assert waited < 120


# -- in this process: one device, the mesh API ---------------------------------------------
def test_sharded_shading_equals_plain_on_one_device():
    scene = vlmfit.load_scene("cornell", width=12, height=12)
    vlm = vlmfit.vlm_from_scene(scene, 0, offset=0.01)
    mesh = vlmfit.receiver_mesh()
    plain = vlmfit.render_view(scene, vlm, scene.camera, indirect_only=True, model="shadowed")
    sharded = vlmfit.render_view(scene, vlm, scene.camera, indirect_only=True,
                                 model="shadowed", mesh=mesh)
    np.testing.assert_allclose(sharded.indirect, plain.indirect, rtol=1e-6, atol=1e-9)
    p, n, a, i = plain.gbuffer.covered()
    one = vlmfit.shade_indirect(p[:7], n[:7], a[:7], i[:7], vlm, plain.radiance)
    two = vlmfit.shade_indirect(p[:7], n[:7], a[:7], i[:7], vlm, plain.radiance, mesh=mesh)
    np.testing.assert_allclose(np.asarray(two), np.asarray(one), rtol=1e-6, atol=1e-9)


def test_process_rows_and_environment(monkeypatch):
    mesh = vlmfit.receiver_mesh()
    d = vlmfit.internal.mesh_size(mesh)
    assert vlmfit.internal.padded_rows(5, mesh) % d == 0
    assert vlmfit.internal.process_rows(4 * d, mesh) == (0, 4 * d)
    with pytest.raises(vlmfit.VlmfitError, match="this process holds rows"):
        vlmfit.internal.global_rows(np.zeros((3, 2)), 4 * d, mesh)
    monkeypatch.delenv("JAX_COORDINATOR_ADDRESS", raising=False)
    assert vlmfit.internal.distributed_environment() is None
    monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "10.0.0.1:1234")
    monkeypatch.setenv("JAX_NUM_PROCESSES", "4")
    monkeypatch.setenv("JAX_PROCESS_ID", "two")
    with pytest.raises(vlmfit.VlmfitError, match="JAX_PROCESS_ID must be an integer"):
        vlmfit.internal.distributed_environment()
    monkeypatch.setenv("JAX_PROCESS_ID", "2")
    assert vlmfit.internal.distributed_environment() == {"coordinator_address": "10.0.0.1:1234",
                                                "num_processes": 4, "process_id": 2}


def _cli_fit_args(tmp_path, steps=3):
    """`python` arguments of a small `vlmfit fit` of three Cornell walls to two views."""
    import optim

    scene = vlmfit.load_scene("cornell", width=16, height=16)
    mask = np.isin(np.array(scene.names)[scene.ids], ("floor", "back_wall", "red_wall"))
    vlmfit.save_vlm(vlmfit.vlm_from_scene(scene, 0, offset=0.01, mask=mask),
                    str(tmp_path / "start.ply"))
    vlmfit.save_views(list(optim.cornell_views(16)[0][:2]), str(tmp_path / "views.json"))
    return ["-m", "app", "fit", "--scene", "cornell", "--vlm", str(tmp_path / "start.ply"),
            "--views", str(tmp_path / "views.json"), "--steps", str(steps), "--pixels", "40",
            "--spp", "8", "--no-linear"]


@pytest.mark.slow
def test_a_dead_coordinator_stops_the_cli_with_one_line(tmp_path):
    import signal
    import threading

    args = _cli_fit_args(tmp_path, steps=100000) + ["--tol", "0", "--distributed"]
    port = _free_port()
    procs = [subprocess.Popen(
        [sys.executable, *args, "--out", str(tmp_path / f"out_{k}")], cwd=ROOT,
        env=_env(1, JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}", JAX_NUM_PROCESSES=2,
                 JAX_PROCESS_ID=k, VLMFIT_DISTRIBUTED_TIMEOUT=10, VLMFIT_XLA_CACHE="off"),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
        for k in range(2)]
    fitting = threading.Event()

    def watch_coordinator():  # the fit has started once the progress bar counts steps
        seen = b""
        while chunk := procs[0].stdout.read1(4096):
            seen = (seen + chunk)[-4096:]
            if b"/100000 [" in seen:
                fitting.set()

    reader = threading.Thread(target=watch_coordinator, daemon=True)
    reader.start()
    assert fitting.wait(600), "process 0 never started fitting"
    os.killpg(procs[0].pid, signal.SIGKILL)  # the supervisor and its child
    t0 = time.monotonic()
    text = procs[1].communicate(timeout=300)[0].decode(errors="replace")
    procs[0].wait(timeout=60)
    reader.join(60)
    procs[0].stdout.close()
    assert procs[1].returncode == vlmfit.internal.LOST_PROCESS_STATUS, text[-4000:]
    errors = [line for line in text.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: lost process 0 of 2, the "
                                                     "coordinator"), text[-4000:]
    assert text.rstrip().endswith(errors[0]), text[-4000:]
    assert "Check failure" not in text and "Traceback" not in text, text[-4000:]
    assert time.monotonic() - t0 < 120


@pytest.mark.slow
def test_cli_fit_on_two_processes_equals_one(tmp_path):
    args = _cli_fit_args(tmp_path)

    def start(out, env, *extra):
        return subprocess.Popen([sys.executable, *args, *extra, "--out", str(out)], cwd=ROOT,
                                env=dict(env, VLMFIT_XLA_CACHE="off"), text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)

    one = start(tmp_path / "one", _env(1))
    text = one.communicate(timeout=900)[0]
    assert one.returncode == 0, text[-4000:]
    port = _free_port()
    procs = [start(tmp_path / f"two_{k}", _env(1, JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
                                               JAX_NUM_PROCESSES=2, JAX_PROCESS_ID=k),
                   "--distributed") for k in range(2)]
    for k, p in enumerate(procs):
        text = p.communicate(timeout=900)[0]
        assert p.returncode == 0, f"process {k}:\n{text[-4000:]}"
    a = vlmfit.load_vlm(str(tmp_path / "one" / "vlm.ply"))
    b = vlmfit.load_vlm(str(tmp_path / "two_0" / "vlm.ply"))
    assert _rel(b.vertices, a.vertices) <= RTOL and _rel(b.colors, a.colors) <= RTOL
    # the references: each process traced its band of rows; the gathered image is exact
    np.testing.assert_array_equal(vlmfit.read_image(str(tmp_path / "two_0" / "target_1.exr")),
                                  vlmfit.read_image(str(tmp_path / "one" / "target_1.exr")))
    fa = vlmfit.read_image(str(tmp_path / "one" / "fit_0.exr"))
    fb = vlmfit.read_image(str(tmp_path / "two_0" / "fit_0.exr"))
    np.testing.assert_allclose(fb, fa, rtol=1e-5, atol=1e-6 * float(np.abs(fa).max()))
    assert not (tmp_path / "two_1").exists() or not any((tmp_path / "two_1").iterdir())
