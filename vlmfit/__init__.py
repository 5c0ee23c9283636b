"""vlmfit: Virtual Light Meshes in JAX.

The core model: scenes, VLMs, real lights, the exact clipped polygon form factor,
two-phase shading, the candidate grid, views, G-buffers, references and images.
Conventions: right-handed, Y up, metres, radians, linear RGB float32; a triangle
`(a, b, c)` emits on the side of `(b - a) x (c - a)`.

These names are the library's public API. What the sibling packages (`optim`, `render`,
`app`), the experiments and the tests also need is in :mod:`vlmfit.internal`.
"""

import importlib.metadata as _metadata

from vlmfit import internal as internal
from vlmfit._errors import VlmfitError as VlmfitError
from vlmfit._formfactor.form_factor import (
    compiled_gradients_available as compiled_gradients_available,
)
from vlmfit._formfactor.form_factor import form_factor as form_factor
from vlmfit._grid.grid import Grid as Grid
from vlmfit._grid.grid import build_grid as build_grid
from vlmfit._grid.grid import grid_energy_loss as grid_energy_loss
from vlmfit._grid.grid import suggest_grid as suggest_grid
from vlmfit._parallel.distributed import initialize_distributed as initialize_distributed
from vlmfit._parallel.distributed import receiver_mesh as receiver_mesh
from vlmfit._reference.files import write_reference as write_reference
from vlmfit._reference.images import read_image as read_image
from vlmfit._reference.images import tonemap as tonemap
from vlmfit._reference.images import write_exr as write_exr
from vlmfit._reference.images import write_png as write_png
from vlmfit._reference.reference import ReferenceResult as ReferenceResult
from vlmfit._reference.reference import render_reference as render_reference
from vlmfit._reference.targets import load_target as load_target
from vlmfit._scene.camera import Camera as Camera
from vlmfit._scene.cornell import cornell_box as cornell_box
from vlmfit._scene.lights import DirectionalLight as DirectionalLight
from vlmfit._scene.lights import PointLight as PointLight
from vlmfit._scene.lights import SpotLight as SpotLight
from vlmfit._scene.loader import load_scene as load_scene
from vlmfit._scene.scene import Scene as Scene
from vlmfit._scene.scenes_dir import scene_path as scene_path
from vlmfit._scene.scenes_dir import scenes_dir as scenes_dir
from vlmfit._scene.views import View as View
from vlmfit._scene.views import load_views as load_views
from vlmfit._scene.views import save_views as save_views
from vlmfit._scene.views import scene_view as scene_view
from vlmfit._shading.model import LARGE_FACE_MODEL as LARGE_FACE_MODEL
from vlmfit._shading.model import REAL_SCENE_MODEL as REAL_SCENE_MODEL
from vlmfit._shading.model import SEED_MODEL as SEED_MODEL
from vlmfit._shading.model import SHADOWED_MODEL as SHADOWED_MODEL
from vlmfit._shading.model import ShadingModel as ShadingModel
from vlmfit._shading.model import model_of as model_of
from vlmfit._shading.model import shading_model as shading_model
from vlmfit._shading.render import RenderResult as RenderResult
from vlmfit._shading.render import render_blocks as render_blocks
from vlmfit._shading.render import render_view as render_view
from vlmfit._shading.render import vlm_face_radiance as vlm_face_radiance
from vlmfit._shading.render_memory import render_memory_budget as render_memory_budget
from vlmfit._shading.shading import shade_direct as shade_direct
from vlmfit._shading.shading import shade_indirect as shade_indirect
from vlmfit._shading.shading import vlm_radiance as vlm_radiance
from vlmfit._visibility.gbuffer import GBuffer as GBuffer
from vlmfit._visibility.gbuffer import render_gbuffer as render_gbuffer
from vlmfit._visibility.visibility import light_visibility as light_visibility
from vlmfit._visibility.visibility import vlm_occlusion as vlm_occlusion
from vlmfit._visibility.visibility import vlm_occlusion_pairs as vlm_occlusion_pairs
from vlmfit._vlm.build import cornell_vlm as cornell_vlm
from vlmfit._vlm.build import vlm_from_scene as vlm_from_scene
from vlmfit._vlm.edit import edit_objects as edit_objects
from vlmfit._vlm.edit import object_ids as object_ids
from vlmfit._vlm.files import load_vlm as load_vlm
from vlmfit._vlm.files import save_vlm as save_vlm
from vlmfit._vlm.paint import export_paint_images as export_paint_images
from vlmfit._vlm.paint import load_paint_exposures as load_paint_exposures
from vlmfit._vlm.vlm import MERGED_ID as MERGED_ID
from vlmfit._vlm.vlm import VLM as VLM
from vlmfit._xla_cache import enable_compilation_cache as enable_compilation_cache

try:
    __version__ = _metadata.version("vlmfit")
except _metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0"
