"""Subprocess side of tests/test_distributed.py: a small Cornell fit on a device mesh.

Run as `python -m tests._distributed_worker MODE OUT` with `XLA_FLAGS` forcing host
devices (and, for several processes, `JAX_COORDINATOR_ADDRESS`, `JAX_NUM_PROCESSES`,
`JAX_PROCESS_ID`). Modes:

- `grad`: in one process, the plain problem (one device) and the sharded one on all
  devices: loss, gradient, the colour design's normal equations, and whether the
  sharded gradient still calls the form factor's C++ kernel inside `shard_map`; and a
  render without and with the mesh; `OUT` (.npz) gets them.
- `compare`: the plain problem and the sharded one on all devices, as `grad` plus a
  10-step BFGS fit of each.
- `plain`: the 10-step fit on the plain problem; `OUT` gets the fitted VLM and the rays
  the scene's ray caster cast while the problem was built and fitted, per calling
  function (`rays_<function>`).
- `sharded`: the same fit on a :class:`optim.ShardedProblem` over all devices of all
  processes (`jax.distributed` when the environment says so); every process passes
  `OUT`'s folder/checkpoint_<id>.npz as its checkpoint and writes its rays to
  `OUT`'s folder/rays_<id>.npz; process 0 writes `OUT`.
- `die`: two processes; process 1 exits after the first loss, process 0 keeps
  evaluating the loss (it must stop with an error, not hang).
"""

from __future__ import annotations

import os
import sys

from tests._cornell_walls import SIZE, walls_setup  # run as -m tests._distributed_worker

PIXELS = 50  # not a multiple of the shards: padding rows are exercised
STEPS = 10


def ray_counts(counter) -> dict:
    return {f"rays_{k}": v for k, v in counter.counts.items()}


def build(sharded: bool, mesh=None, counted: bool = False):
    """The problem: two Cornell views, a walls VLM, shadowed model, targets rendered by
    the same VLM with other colours (positions and colours free). With `counted`,
    `(problem, counter)`: the rays cast from the problem's construction on."""
    import numpy as np

    import optim
    import vlmfit

    scene, start, views = walls_setup()
    truth = vlmfit.VLM(vertices=start.vertices, faces=start.faces,
                       colors=np.asarray(start.colors) * 1.4 + 0.05, ids=start.ids)
    targets = [vlmfit.render_view(scene, truth, v.camera, v.lights, indirect_only=True,
                                  model="shadowed").indirect for v in views]
    param = optim.Parameterisation(start, positions="free")
    tv = [optim.TrainingView(v.camera, v.lights, t) for v, t in zip(views, targets)]
    kw = dict(pixels_per_view=PIXELS, priors=optim.Priors(ridge=1e-3), model="shadowed")
    counter = vlmfit.internal.count_rays(scene) if counted else None
    if sharded:
        problem = optim.sharded_fit_problem(scene, param, tv, mesh=mesh, **kw)
    else:
        problem = optim.FitProblem(scene, param, tv, **kw)
    return (problem, counter) if counted else problem


def loss_and_grad(problem):
    import equinox as eqx
    import jax
    import numpy as np

    y = problem.param.init()
    loss, grad = eqx.filter_jit(jax.value_and_grad(problem.loss))(y, problem.args)
    return float(loss), {k: np.asarray(v) for k, v in grad.items()}


def run_fit(problem, checkpoint=None):
    import numpy as np

    import optim

    res = optim.fit(problem, solver="bfgs", max_steps=STEPS, tol=0.0, fallback=None,
                    checkpoint_path=checkpoint, checkpoint_every=5)
    return {"vertices": np.asarray(res.vlm.vertices), "colors": np.asarray(res.vlm.colors),
            "losses": np.asarray(res.losses)}


def custom_call_inside(problem) -> tuple[bool, bool]:
    """`(inside, outside)`: whether the sharded gradient's jaxpr calls the form factor's
    C++ kernel inside a `shard_map`, and whether it calls it anywhere else."""
    import jax

    y = problem.param.init()
    eqns = jax.make_jaxpr(jax.grad(problem.loss))(y, problem.args).jaxpr.eqns
    name = "vlmfit_form_factor_"
    inside = any(name in str(e.params["jaxpr"]) for e in eqns
                 if e.primitive.name == "shard_map")
    outside = any(name in str(e) for e in eqns if e.primitive.name != "shard_map")
    return inside, outside


def renders(mesh):
    """A view's indirect image (shadowed model) without and with the pixel-split mesh."""
    import optim
    import vlmfit

    scene = vlmfit.load_scene("cornell", width=SIZE, height=SIZE)
    vlm = vlmfit.vlm_from_scene(scene, 0, offset=0.01)
    view = optim.cornell_views(SIZE)[0][1]
    return tuple(vlmfit.render_view(scene, vlm, view.camera, view.lights, model="shadowed",
                                    mesh=m).combined for m in (None, mesh))


def normal_equations(problem):

    a, b = problem.color_design(problem.param.init())
    a = a.reshape(-1, a.shape[-1])
    return a.T @ a, a.T @ b.reshape(-1)


def main(mode: str, out: str) -> int:
    import numpy as np

    import vlmfit

    if mode in ("sharded", "die") and vlmfit.internal.distributed_environment():
        vlmfit.initialize_distributed()
    import jax


    if mode in ("grad", "compare"):
        plain = build(False)
        res = {}
        l0, g0 = loss_and_grad(plain)
        ata0, atb0 = normal_equations(plain)
        res.update(plain_loss=l0, plain_ata=ata0, plain_atb=atb0,
                   **{f"plain_grad_{k}": v for k, v in g0.items()})
        if mode == "compare":
            res.update({f"plain_fit_{k}": v for k, v in run_fit(plain).items()})
        for name, devices in (("all", jax.devices()),):
            sp = build(True, vlmfit.receiver_mesh(devices))
            lo, g = loss_and_grad(sp)
            ata, atb = normal_equations(sp)
            res.update({f"{name}_loss": lo, f"{name}_ata": ata, f"{name}_atb": atb,
                        f"{name}_devices": len(devices),
                        **{f"{name}_grad_{k}": v for k, v in g.items()}})
            if mode == "compare":
                res.update({f"{name}_fit_{k}": v for k, v in run_fit(sp).items()})
            if name == "all":
                res["custom_call"] = custom_call_inside(sp)
                res["kernel_built"] = vlmfit.compiled_gradients_available()
                if mode == "grad":
                    res["plain_render"], res["all_render"] = renders(sp.mesh)
        with vlmfit.internal.atomic_path(out) as tmp:
            np.savez(tmp, **res)
        return 0
    if mode == "plain":
        problem, counter = build(False, counted=True)
        fitted = run_fit(problem)
        with vlmfit.internal.atomic_path(out) as tmp:
            np.savez(tmp, **fitted, **ray_counts(counter))
        return 0
    if mode == "sharded":
        problem, counter = build(True, counted=True)
        ckpt = os.path.join(os.path.dirname(out), f"checkpoint_{jax.process_index()}.npz")
        fitted = run_fit(problem, checkpoint=ckpt)
        rays = os.path.join(os.path.dirname(out), f"rays_{jax.process_index()}.npz")
        with vlmfit.internal.atomic_path(rays) as tmp:
            np.savez(tmp, **ray_counts(counter))
        if vlmfit.internal.is_writer():
            with vlmfit.internal.atomic_path(out) as tmp:
                np.savez(tmp, processes=jax.process_count(), devices=len(jax.devices()),
                         **fitted)
        return 0
    if mode == "die":
        import equinox as eqx

        problem = build(True)
        loss = eqx.filter_jit(problem.loss)
        y = problem.param.init()
        print(f"process {jax.process_index()}: loss {float(loss(y, problem.args))}",
              flush=True)
        if jax.process_index() == 1:
            os._exit(3)
        for _ in range(1000):
            float(loss(y, problem.args))
        return 0
    raise SystemExit(f"unknown mode {mode!r}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
