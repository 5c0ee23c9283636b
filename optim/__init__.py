"""optim: fit Virtual Light Meshes to target images.

- :class:`Parameterisation`: which VLM quantities move (positions free / along normals /
  frozen, colours through a softplus, frozen objects).
- :class:`FitProblem`, :class:`TrainingView`, :class:`Priors`: residuals of the VLM's
  indirect light against targets in several views, plus priors.
- :func:`fit`: optimistix Levenberg-Marquardt, Gauss-Newton, BFGS, L-BFGS or Adam (optax),
  driven step by step (per-step loss, checkpoints, resume, fallback, Ctrl-C safe).
- :class:`ShardedProblem`, :func:`sharded_fit_problem`: the same problem with its
  receivers split over a device mesh (several devices and processes).
- :func:`fit_colors_linear`: the exact bounded linear colours-only stage (its pieces:
  :func:`bounded_colors`, :func:`color_system`, :func:`solve_bounded`, :func:`start_gain`).
- :func:`generate_vlm`, :func:`render_references`, :func:`generate`: semi-automatic
  VLM generation from a scene; :func:`evaluate_vlm`: held-out relative L2 and PSNR.
- :class:`FitSettings`: how a fit is set up (what the commands' workflows take; the
  workflows that write an output folder are :mod:`app`'s: `app.run_fit`,
  `app.fit_to_folder`, `app.run_generate`, `app.run_evaluate`, `app.run_demo`).

:mod:`optim.internal` holds what the application needs beside these.
"""

from optim import internal as internal

from ._checkpoint import load_checkpoint as load_checkpoint
from ._checkpoint import save_checkpoint as save_checkpoint
from ._cluster import GEOMETRY_WEIGHT as GEOMETRY_WEIGHT
from ._cluster import MAX_GAP as MAX_GAP
from ._cluster import MERGED_ID as MERGED_ID
from ._cluster import cluster_faces as cluster_faces
from ._cluster import face_features as face_features
from ._cluster import merge_clusters as merge_clusters
from ._cluster import radiance_clusters as radiance_clusters
from ._cluster import widest_gap as widest_gap
from ._colors import bounded_colors as bounded_colors
from ._colors import color_system as color_system
from ._colors import fit_colors_linear as fit_colors_linear
from ._colors import solve_bounded as solve_bounded
from ._colors import start_gain as start_gain
from ._cornell import cornell_views as cornell_views
from ._evaluate import DEFAULT_MODEL as DEFAULT_MODEL
from ._evaluate import LARGE_SCENE_MODEL as LARGE_SCENE_MODEL
from ._evaluate import LARGE_SCENE_TRIANGLES as LARGE_SCENE_TRIANGLES
from ._evaluate import check_render_memory as check_render_memory
from ._evaluate import evaluate_vlm as evaluate_vlm
from ._evaluate import model_for_scene as model_for_scene
from ._evaluate import psnr as psnr
from ._evaluate import relative_l2 as relative_l2
from ._fit import FitProgress as FitProgress
from ._fit import FitResult as FitResult
from ._fit import fit as fit
from ._footprint import MIDPOINT_WEIGHT as MIDPOINT_WEIGHT
from ._footprint import anticipated_lights as anticipated_lights
from ._footprint import cell_radiance as cell_radiance
from ._footprint import footprint_cells as footprint_cells
from ._footprint import radiance_footprints as radiance_footprints
from ._generate import GenerateResult as GenerateResult
from ._generate import check_views as check_views
from ._generate import decimate as decimate
from ._generate import default_problem as default_problem
from ._generate import generate as generate
from ._generate import generate_vlm as generate_vlm
from ._generate import render_references as render_references
from ._generate import start_from_faces as start_from_faces
from ._generate import visible_faces as visible_faces
from ._memory import MemoryEstimate as MemoryEstimate
from ._memory import available_memory as available_memory
from ._memory import check_fit_memory as check_fit_memory
from ._memory import check_memory as check_memory
from ._memory import estimate_fit_bytes as estimate_fit_bytes
from ._memory import fit_memory_estimate as fit_memory_estimate
from ._params import Parameterisation as Parameterisation
from ._params import inverse_softplus as inverse_softplus
from ._params import softplus as softplus
from ._priors import Priors as Priors
from ._problem import FitProblem as FitProblem
from ._problem import TrainingView as TrainingView
from ._search import search_budget as search_budget
from ._settings import SEARCH_BUDGETS as SEARCH_BUDGETS
from ._settings import FitSettings as FitSettings
from ._settings import heldout_samples as heldout_samples
from ._settings import load_targets as load_targets
from ._settings import preflight_generate as preflight_generate
from ._sharding import ShardedProblem as ShardedProblem
from ._sharding import sharded_fit_problem as sharded_fit_problem
from ._sharding import shared_references as shared_references
from ._solvers import SOLVERS as SOLVERS
from ._solvers import make_solver as make_solver
from ._solvers import scalable_solver as scalable_solver
