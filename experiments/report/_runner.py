"""The speed-against-accuracy report: one command that runs the experiments
and writes `DIR/report.md` with PNG charts and CSV tables beside it.

    python -m experiments.report --out out/report [--quick | --smoke]
    vlmfit report --out out/report [--quick]

Sections (each a function returning its tables and writing its PNG; a section whose
dependency is missing is reported as "not run: <reason>"):

1. error against frame time, the Pareto front (Cornell box; JAX and GL renderers);
1b. the same on a large scene (Sponza, generated unfitted VLMs, a held-out view);
2. error against fitting wall time per solver (the fitting contributor's experiment);
3. error against VLM size, unfitted against fitted;
3b. the same on a large scene (Sponza, 500 to 16,000 faces, `vlmfit generate`'s pipeline);
4. the seed's Tables 5.1-5.3 on this machine beside the seed's GTX 950 numbers;
5. the stability map: per solver and failure-prone situation, the fraction of seeds
   that converge, the final error and an image of a failure.

Sizes: the default (full) mode is meant to finish in under 30 minutes on 2 CPU cores
before section 3b, whose six Sponza fits (500 to 16,000 faces, 100 steps each) add about
45 minutes (47 min at load 8-15); `--quick` in under 5 before 3b, which adds about 3
(500 and 2,000 faces, 10 steps); `--smoke` (tests) in a few minutes. Every number in the
report is measured by the run that wrote it.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import shutil
import tempfile
import time

MODES = {
    # Cornell views: width = height, training-reference spp, held-out-reference spp,
    # held-out / training views (optim.cornell_views' 3 held-out and 9 training views),
    # timing repeats
    "smoke": {"size": 24, "spp": 64, "heldout_spp": 64, "heldout": 1, "train": 2,
              "repeats": 2},
    "quick": {"size": 32, "spp": 128, "heldout_spp": 512, "heldout": 3, "train": 3,
              "repeats": 5},
    "full": {"size": 48, "spp": 256, "heldout_spp": 1024, "heldout": 3, "train": 9,
             "repeats": 7},
}
SECTION_ORDER = ("pareto", "pareto_large", "solvers", "size", "size_large", "seed",
                 "stability")
# execution order: fits (size) first, so the Pareto front can include fitted VLMs; the
# large scene's size curve, the longest section, last
RUN_ORDER = ("size", "pareto", "pareto_large", "solvers", "seed", "stability", "size_large")


def _sections():
    from . import (
        _large,
        _pareto,
        _seed,
        _size,
        _size_large,
        _solvers,
        _stability,
    )

    return {
        "size": lambda ctx, a: _size.run(ctx, a.out, a.mode, a.repeats),
        "pareto": lambda ctx, a: _pareto.run(ctx, a.out, a.mode, a.repeats,
                                                    a.tolerance),
        "pareto_large": lambda ctx, a: _large.run(ctx, a.out, a.mode, a.repeats,
                                                         a.tolerance),
        "size_large": lambda ctx, a: _size_large.run(ctx, a.out, a.mode),
        "solvers": lambda ctx, a: _solvers.run(ctx, a.out, a.mode),
        "seed": lambda ctx, a: _seed.run(ctx, a.out, a.mode, a.repeats),
        "stability": lambda ctx, a: _stability.run(ctx, a.out, a.mode),
    }


TITLES = {
    "pareto": "1. Error against frame time (Pareto front), Cornell box",
    "pareto_large": "1b. Error against frame time (Pareto front), large scene (Sponza)",
    "solvers": "2. Error against fitting wall time, per solver",
    "size": "3. Error against VLM size: unfitted against fitted",
    "size_large": "3b. Error against VLM size on a large scene (Sponza)",
    "seed": "4. The seed's tables on this machine",
    "stability": "5. Stability map",
}


@contextlib.contextmanager
def run_compile_cache():
    """A JAX compilation cache in a temporary folder for the duration of one report run
    (then removed, and JAX's settings restored): a computation traced again with the
    same shapes (a solver restarted on the same problem, a rebuilt grid) reuses its
    executable instead of compiling again. Every first compilation still happens in the
    run, and in its timings. Left alone if the caller already set a cache folder."""
    import jax

    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    old = {k: getattr(jax.config, k) for k in keys}
    if old[keys[0]]:
        yield old[keys[0]]
        return
    try:
        from jax.experimental.compilation_cache import compilation_cache as cc
    except ImportError:  # pragma: no cover - older JAX
        cc = None
    tmp = tempfile.mkdtemp(prefix="vlmfit-report-xla-")
    jax.config.update(keys[0], tmp)
    jax.config.update(keys[1], 0.2)
    if cc is not None:
        cc.reset_cache()
    try:
        yield tmp
    finally:
        for k, v in old.items():
            jax.config.update(k, v)
        if cc is not None:
            cc.reset_cache()
        shutil.rmtree(tmp, ignore_errors=True)


def run_report(out: str, mode: str = "quick", tolerance: float = 0.12, only=None,
               repeats: int | None = None, log=print) -> dict:
    """Run the report into folder `out`; returns a dict with `path` (report.md),
    `seconds`, `headline` and `sections` (name -> SectionResult).

    `mode`: "smoke", "quick" or "full"; `only`: optional subset of section names
    (the others are reported as "not run: not selected")."""
    with run_compile_cache():
        return _run_report(out, mode, tolerance, only, repeats, log)


def _run_report(out, mode, tolerance, only, repeats, log) -> dict:
    from vlmfit.internal import atomic_write_text

    from ._common import SectionResult, machine, machine_line, run_section, write_csv
    from ._cornell import Cornell

    if mode not in MODES:
        raise ValueError(f"mode must be one of {tuple(MODES)}, got {mode!r}")
    cfg = dict(MODES[mode])
    if repeats is not None:
        cfg["repeats"] = int(repeats)
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    c0 = time.process_time()
    m = machine()
    ctx = {"machine": m, "machine_line": machine_line(m), "mode": mode, "cfg": cfg,
           "vlms": {}, "log": log}
    log(f"report ({mode}) on {ctx['machine_line']} -> {out}")
    ctx["cornell"] = Cornell(cfg["size"], cfg["size"], cfg["spp"], cfg["heldout"],
                             cfg["train"], heldout_spp=cfg["heldout_spp"])
    args = argparse.Namespace(out=out, mode=mode, repeats=cfg["repeats"],
                              tolerance=tolerance)
    funcs = _sections()
    results = {}
    for name in RUN_ORDER:
        if only and name not in only:
            results[name] = SectionResult(TITLES[name], not_run="not selected (--only)")
            continue
        log(f"[{time.perf_counter() - t0:7.1f} s] section {name} ...")
        r = run_section(TITLES[name], funcs[name], ctx, args, log=log)
        r.title = TITLES[name]
        results[name] = r
        state = f"not run: {r.not_run}" if r.not_run else "done"
        log(f"[{time.perf_counter() - t0:7.1f} s] section {name}: {state} "
            f"({r.seconds:.1f} s, {r.cpu_seconds:.1f} s CPU)")
        for tname, rows in r.tables.items():
            write_csv(os.path.join(out, f"{tname}.csv"), rows)
    seconds = time.perf_counter() - t0
    ctx["cpu_seconds"] = time.process_time() - c0
    headline = _headline(results, ctx)
    path = _write_markdown(out, results, ctx, headline, seconds, tolerance)
    sections = {k: {"not_run": v.not_run, "seconds": v.seconds, "cpu_seconds": v.cpu_seconds,
                    "tables": sorted(v.tables), "figures": v.figures, "notes": v.notes}
                for k, v in results.items()}
    atomic_write_text(os.path.join(out, "report.json"), json.dumps(
        {"machine": m, "mode": mode, "config": cfg, "seconds": seconds, "headline": headline,
         "cpu_seconds": ctx["cpu_seconds"], "sections": sections}, indent=1, default=str))
    log(f"report written: {path} ({seconds:.1f} s)")
    return {"path": path, "seconds": seconds, "headline": headline, "sections": results}


def _headline(results, ctx) -> dict:
    h = {}
    for r in results.values():
        h.update(r.headline)
    # frame time of the smallest VLM that reached the goal (or the best one)
    label = h.get("smallest_vlm_label")
    pareto = results.get("pareto")
    if label and pareto and "pareto_cornell" in pareto.tables:
        rows = [r for r in pareto.tables["pareto_cornell"]
                if r["vlm"] == label and r["grid"] == "none"]
        if rows:
            txt = f"JAX {rows[0]['jax_ms']:.2f} ms ({rows[0]['model']} model)"
            if "gl_ms" in rows[0]:
                txt += f", GL {rows[0]['gl_ms']:.2f} ms ({rows[0]['gl_model']} model)"
            h["smallest_vlm_frame_time"] = txt + f" ({ctx['cornell'].width}x" \
                                                 f"{ctx['cornell'].height}, no grid)"
    return h


def _write_markdown(out, results, ctx, headline, seconds, tolerance) -> str:
    from vlmfit.internal import atomic_write_text

    from ._common import markdown_table

    m = ctx["machine"]
    cfg = ctx["cfg"]
    cb = ctx["cornell"]
    flag = {"smoke": " --smoke", "quick": " --quick", "full": ""}[ctx["mode"]]
    lines = ["# vlmfit speed against accuracy report", "",
             f"Generated {datetime.datetime.now().isoformat(timespec='seconds')} by "
             f"`vlmfit report --out DIR{flag}` (= `python -m experiments.report`) in "
             f"{seconds:.1f} s wall, {ctx['cpu_seconds']:.1f} s CPU of this process "
             f"(load average at the end: {_loadavg()}; other work on the machine slows "
             "the wall clock).", "",
             "## Machine", "",
             f"- platform: {m['platform']}",
             f"- CPU count: {m['cpu_count']} ({m['cpus_usable']} usable), "
             f"processor: {m['processor']}",
             f"- Python {m['python']}, JAX {m.get('jax')} on {m.get('jax_devices', '?')}", "",
             f"Mode `{ctx['mode']}`: Cornell held-out views {cb.width}x{cb.height}, "
             f"{len(cb.heldout_views)} held-out view(s) (cameras and point lights not used "
             f"for fitting; views from `{cb.views_source}`), {len(cb.train_views)} training "
             f"views, references {cb.spp} spp (training) and {cb.heldout_spp} spp "
             "(held-out) from the project's one-bounce path tracer, timings = median of "
             f"{cfg['repeats']} repeats after a warm-up, spread = half the interquartile "
             "range. Errors are relative L2 of the indirect image. Every table names the "
             "shading model of its figures: column `model` (the model the row's images, "
             "errors and frames were shaded with; a grid-build table, which shades "
             "nothing, says so), and where a row also holds figures of another path, "
             "`gl_model` (its GL frames), `jax_model` (its JAX frames) and `fit_model` "
             "(the fit's training loss). XLA executables are "
             "shared within the run through a temporary JAX compilation cache (a "
             "computation traced again with the same shapes is not compiled twice; "
             "every first compilation is in the timings; the cache starts empty).", "",
             "## Headline figures", ""]
    names = {"smallest_vlm": "Smallest VLM reaching 0.12 relative L2 (Cornell held-out)",
             "smallest_vlm_frame_time": "Its frame time",
             "grid_speedup_jax": "Grid speedup, Cornell (JAX frame)",
             "grid_speedup_jax_config": "  Cornell grid, JAX",
             "grid_speedup_gl": "Grid speedup, Cornell (GL frame)",
             "grid_speedup_gl_config": "  Cornell grid, GL",
             "grid_speedup_sponza_gl": "Grid speedup on the large scene (GL frame)",
             "grid_speedup_sponza_gl_config": "  measured on",
             "large_scene_pick": f"Large scene, `--tolerance {tolerance}` pick",
             "large_scene_size_curve": "Large scene, error against VLM size",
             "fast_builder_speedup": "Fast builder speedup over the seed's builder",
             "fast_builder_speedup_config": "  measured on"}
    shown = False
    for key, title in names.items():
        if key in headline:
            v = headline[key]
            v = f"{v:.2f}x" if isinstance(v, float) else v
            lines.append(f"- {title}: {v}")
            shown = True
    for key, v in headline.items():
        if key not in names and not key.endswith(("_label", "_kind")):
            lines.append(f"- {key}: {v:.4g}" if isinstance(v, float) else f"- {key}: {v}")
            shown = True
    if not shown:
        lines.append("_No headline figure could be measured in this run._")
    lines.append("")
    for name in SECTION_ORDER:
        r = results[name]
        lines += [f"## {r.title}", ""]
        if r.not_run:
            lines += [f"**not run: {r.not_run}**", ""]
            continue
        lines.append(f"_Section wall time {r.seconds:.1f} s ({r.cpu_seconds:.1f} s CPU)._")
        lines.append("")
        for png in r.figures:
            lines += [f"![{png}]({png})", ""]
        for t in r.text:
            lines += [t, ""]
        for note in r.notes:
            lines += [f"- {note}"]
        if r.notes:
            lines.append("")
        for tname, rows in r.tables.items():
            lines += [f"Table `{tname}` ([{tname}.csv]({tname}.csv)):", "",
                      markdown_table(rows), ""]
    path = os.path.join(out, "report.md")
    atomic_write_text(path, "\n".join(lines))
    return path


def _loadavg() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


def build_parser(p=None):
    from app.commands.report import add_report_arguments

    p = p or argparse.ArgumentParser(prog="python -m experiments.report",
                                     description=__doc__.split("\n\n")[0])
    return add_report_arguments(p)


def print_headline(result: dict) -> None:
    """Print the headline figures of a :func:`run_report` result, one a line."""
    for k, v in result["headline"].items():
        if not k.endswith(("_label", "_kind")):
            print(f"{k}: {v}")


def main(argv=None) -> int:
    from app.commands.report import report_mode

    args = build_parser().parse_args(argv)
    print_headline(run_report(args.out, report_mode(args), args.tolerance, args.only,
                              args.repeats))
    return 0

