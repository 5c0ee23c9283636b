"""`vlmfit demo`: the main job, the whole pipeline on the embedded Cornell box.

The work is :func:`app.run_demo` (references, generation and fit with
:func:`optim.generate`, held-out evaluation, the output folder); this prints one line.
"""

from __future__ import annotations

from ._common import add_model_argument
from .fit import add_solver_argument


def register(sub):
    p = sub.add_parser("demo", help="the whole pipeline on the Cornell box",
                       description="References, VLM generation, fit and held-out evaluation "
                                   "on the embedded Cornell box (a few minutes on 2 cores).")
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--size", type=int, default=64, help="image width and height (default 64)")
    p.add_argument("--budget", type=int, default=64, help="VLM triangles (default 64)")
    p.add_argument("--steps", type=int, default=300, help="solver steps (default 300)")
    add_solver_argument(p)
    p.add_argument("--positions", default="free", choices=("free", "normal", "frozen"))
    p.add_argument("--pixels", type=int, default=512,
                   help="fit pixels per training view (default 512)")
    p.add_argument("--spp", type=int, default=256, help="training reference spp")
    p.add_argument("--heldout-spp", type=int, default=1024, help="held-out reference spp")
    p.add_argument("--seed", type=int, default=0)
    add_model_argument(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import app

    summary, res = app.run_demo(
        args.out, size=args.size, budget=args.budget, steps=args.steps, solver=args.solver,
        positions=args.positions, pixels=args.pixels, spp=args.spp,
        heldout_spp=args.heldout_spp, seed=args.seed, model=args.model)
    worst = {k: max(r[k] for r in summary["heldout"])
             for k in ("scene34_rel_l2", "start_rel_l2", "fit_rel_l2")}
    print(f"demo: Cornell {args.size}px, {summary['faces']}-face VLM fitted in "
          f"{summary['fit_s']:.0f} s ({res.status}); held-out worst relative L2: 34-tri "
          f"scene VLM {worst['scene34_rel_l2']:.3f}, start {worst['start_rel_l2']:.3f}, "
          f"fitted {worst['fit_rel_l2']:.3f} -> {args.out}/")
    return 0 if res.ok else 1
