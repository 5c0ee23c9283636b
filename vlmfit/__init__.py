"""vlmfit: Virtual Light Meshes in JAX.

The core model: scenes, VLMs, real lights, the exact clipped polygon form factor,
two-phase shading, the candidate grid, views, G-buffers, references and images.
Conventions: right-handed, Y up, metres, radians, linear RGB float32; a triangle
`(a, b, c)` emits on the side of `(b - a) x (c - a)`.
"""

from importlib.metadata import PackageNotFoundError, version

from vlmfit._atomic import atomic_path as atomic_path
from vlmfit._atomic import atomic_write_bytes as atomic_write_bytes
from vlmfit._atomic import atomic_write_text as atomic_write_text
from vlmfit._errors import VlmfitError as VlmfitError
from vlmfit._formfactor.form_factor import (
    compiled_gradients_available as compiled_gradients_available,
)
from vlmfit._formfactor.form_factor import form_factor as form_factor
from vlmfit._formfactor.form_factor import form_factor_autodiff as form_factor_autodiff
from vlmfit._formfactor.form_factor import form_factor_components as form_factor_components
from vlmfit._formfactor.form_factor import form_factor_pairs as form_factor_pairs
from vlmfit._grid.grid import BOUNDS_TOL as BOUNDS_TOL
from vlmfit._grid.grid import CombinedGrid as CombinedGrid
from vlmfit._grid.grid import Grid as Grid
from vlmfit._grid.grid import GridLoss as GridLoss
from vlmfit._grid.grid import GridSuggestion as GridSuggestion
from vlmfit._grid.grid import build_grid as build_grid
from vlmfit._grid.grid import combine_grids as combine_grids
from vlmfit._grid.grid import grid_energy_loss as grid_energy_loss
from vlmfit._grid.grid import suggest_grid as suggest_grid
from vlmfit._grid.seed_kernel import seed_grid_kernel as seed_grid_kernel
from vlmfit._parallel.distributed import RECEIVER_AXIS as RECEIVER_AXIS
from vlmfit._parallel.distributed import distributed_environment as distributed_environment
from vlmfit._parallel.distributed import gather_rows as gather_rows
from vlmfit._parallel.distributed import global_replicated as global_replicated
from vlmfit._parallel.distributed import global_rows as global_rows
from vlmfit._parallel.distributed import initialize_distributed as initialize_distributed
from vlmfit._parallel.distributed import is_writer as is_writer
from vlmfit._parallel.distributed import mesh_size as mesh_size
from vlmfit._parallel.distributed import padded_rows as padded_rows
from vlmfit._parallel.distributed import process_rows as process_rows
from vlmfit._parallel.distributed import receiver_mesh as receiver_mesh
from vlmfit._parallel.distributed import row_sharding as row_sharding
from vlmfit._parallel.distributed import shard_map as shard_map
from vlmfit._parallel.lost_process import LOST_PROCESS_STATUS as LOST_PROCESS_STATUS
from vlmfit._parallel.lost_process import coordinator_lost_line as coordinator_lost_line
from vlmfit._parallel.process_share import gather_shares as gather_shares
from vlmfit._parallel.process_share import process_share as process_share
from vlmfit._parallel.process_share import shared_gbuffer as shared_gbuffer
from vlmfit._parallel.process_share import shared_light_visibility as shared_light_visibility
from vlmfit._parallel.process_share import shared_reference as shared_reference
from vlmfit._reference.files import check_reference_paths as check_reference_paths
from vlmfit._reference.files import relative_mc_error as relative_mc_error
from vlmfit._reference.files import write_reference as write_reference
from vlmfit._reference.images import read_image as read_image
from vlmfit._reference.images import tonemap as tonemap
from vlmfit._reference.images import write_exr as write_exr
from vlmfit._reference.images import write_png as write_png
from vlmfit._reference.reference import ReferenceResult as ReferenceResult
from vlmfit._reference.reference import cosine_directions as cosine_directions
from vlmfit._reference.reference import hemisphere_uniforms as hemisphere_uniforms
from vlmfit._reference.reference import render_reference as render_reference
from vlmfit._reference.targets import load_target as load_target
from vlmfit._reference.targets import load_weight as load_weight
from vlmfit._scene.camera import Camera as Camera
from vlmfit._scene.cornell import cornell_box as cornell_box
from vlmfit._scene.lights import DirectionalLight as DirectionalLight
from vlmfit._scene.lights import PointLight as PointLight
from vlmfit._scene.lights import SpotLight as SpotLight
from vlmfit._scene.lights import light_irradiance as light_irradiance
from vlmfit._scene.lights import light_position as light_position
from vlmfit._scene.lights import lights_irradiance as lights_irradiance
from vlmfit._scene.loader import load_scene as load_scene
from vlmfit._scene.scene import Scene as Scene
from vlmfit._scene.scenes_dir import scene_path as scene_path
from vlmfit._scene.scenes_dir import scenes_dir as scenes_dir
from vlmfit._scene.views import View as View
from vlmfit._scene.views import load_views as load_views
from vlmfit._scene.views import parse_view as parse_view
from vlmfit._scene.views import save_views as save_views
from vlmfit._scene.views import scene_view as scene_view
from vlmfit._shading.model import LARGE_FACE_MODEL as LARGE_FACE_MODEL
from vlmfit._shading.model import REAL_SCENE_MODEL as REAL_SCENE_MODEL
from vlmfit._shading.model import SEED_MODEL as SEED_MODEL
from vlmfit._shading.model import SHADOWED_MODEL as SHADOWED_MODEL
from vlmfit._shading.model import ShadingModel as ShadingModel
from vlmfit._shading.model import model_of as model_of
from vlmfit._shading.model import no_shared_id as no_shared_id
from vlmfit._shading.model import shading_model as shading_model
from vlmfit._shading.render import RenderResult as RenderResult
from vlmfit._shading.render import render_blocks as render_blocks
from vlmfit._shading.render import render_view as render_view
from vlmfit._shading.render import vlm_face_radiance as vlm_face_radiance
from vlmfit._shading.render_memory import RENDER_MEMORY_ENV as RENDER_MEMORY_ENV
from vlmfit._shading.render_memory import RenderBlocks as RenderBlocks
from vlmfit._shading.render_memory import available_memory as available_memory
from vlmfit._shading.render_memory import render_memory_budget as render_memory_budget
from vlmfit._shading.shading import face_irradiance as face_irradiance
from vlmfit._shading.shading import shade_direct as shade_direct
from vlmfit._shading.shading import shade_indirect as shade_indirect
from vlmfit._shading.shading import vlm_radiance as vlm_radiance
from vlmfit._visibility.face_samples import SHADOW_EPS as SHADOW_EPS
from vlmfit._visibility.face_samples import face_orders as face_orders
from vlmfit._visibility.face_samples import lattice_barycentrics as lattice_barycentrics
from vlmfit._visibility.face_samples import lattice_cell as lattice_cell
from vlmfit._visibility.face_samples import light_orders as light_orders
from vlmfit._visibility.face_samples import point_triangle_distance as point_triangle_distance
from vlmfit._visibility.face_samples import ragged_samples as ragged_samples
from vlmfit._visibility.face_samples import ragged_surface_points as ragged_surface_points
from vlmfit._visibility.face_samples import sample_barycentrics as sample_barycentrics
from vlmfit._visibility.face_samples import sample_points as sample_points
from vlmfit._visibility.face_samples import surface_points as surface_points
from vlmfit._visibility.face_samples import surface_reach as surface_reach
from vlmfit._visibility.gbuffer import GBuffer as GBuffer
from vlmfit._visibility.gbuffer import render_gbuffer as render_gbuffer
from vlmfit._visibility.ray_count import RayCounter as RayCounter
from vlmfit._visibility.ray_count import count_rays as count_rays
from vlmfit._visibility.raycast import RayCaster as RayCaster
from vlmfit._visibility.visibility import light_visibility as light_visibility
from vlmfit._visibility.visibility import occlusion_samples as occlusion_samples
from vlmfit._visibility.visibility import shadow_ray_visibility as shadow_ray_visibility
from vlmfit._visibility.visibility import vlm_light_visibility as vlm_light_visibility
from vlmfit._visibility.visibility import vlm_occlusion as vlm_occlusion
from vlmfit._visibility.visibility import vlm_occlusion_pairs as vlm_occlusion_pairs
from vlmfit._vlm.build import concat_vlms as concat_vlms
from vlmfit._vlm.build import cornell_vlm as cornell_vlm
from vlmfit._vlm.build import lattice_subdivide as lattice_subdivide
from vlmfit._vlm.build import subdivide_triangles as subdivide_triangles
from vlmfit._vlm.build import variation_split as variation_split
from vlmfit._vlm.build import vlm_from_scene as vlm_from_scene
from vlmfit._vlm.build import weld as weld
from vlmfit._vlm.edit import edit_factors as edit_factors
from vlmfit._vlm.edit import edit_objects as edit_objects
from vlmfit._vlm.edit import object_ids as object_ids
from vlmfit._vlm.files import load_vlm as load_vlm
from vlmfit._vlm.files import save_vlm as save_vlm
from vlmfit._vlm.paint import PAINT_FILE as PAINT_FILE
from vlmfit._vlm.paint import export_paint_images as export_paint_images
from vlmfit._vlm.paint import load_paint_exposures as load_paint_exposures
from vlmfit._vlm.paint import paint_decode as paint_decode
from vlmfit._vlm.paint import paint_encode as paint_encode
from vlmfit._vlm.paint import paint_exposure as paint_exposure
from vlmfit._vlm.vlm import MERGED_ID as MERGED_ID
from vlmfit._vlm.vlm import VLM as VLM
from vlmfit._vlm.vlm import unit_normals as unit_normals
from vlmfit._xla_cache import enable_compilation_cache as enable_compilation_cache

try:
    __version__ = version("vlmfit")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0"
