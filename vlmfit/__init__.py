"""vlmfit: Virtual Light Meshes in JAX.

The core model: scenes, VLMs, real lights, the exact clipped polygon form factor,
two-phase shading, the candidate grid, views, G-buffers, references and images.
Conventions: right-handed, Y up, metres, radians, linear RGB float32; a triangle
`(a, b, c)` emits on the side of `(b - a) x (c - a)`.
"""

from importlib.metadata import PackageNotFoundError, version

from ._atomic import atomic_path as atomic_path
from ._atomic import atomic_write_bytes as atomic_write_bytes
from ._atomic import atomic_write_text as atomic_write_text
from ._camera import Camera as Camera
from ._cornell import cornell_box as cornell_box
from ._distributed import RECEIVER_AXIS as RECEIVER_AXIS
from ._distributed import distributed_environment as distributed_environment
from ._distributed import gather_rows as gather_rows
from ._distributed import global_replicated as global_replicated
from ._distributed import global_rows as global_rows
from ._distributed import initialize_distributed as initialize_distributed
from ._distributed import is_writer as is_writer
from ._distributed import mesh_size as mesh_size
from ._distributed import padded_rows as padded_rows
from ._distributed import process_rows as process_rows
from ._distributed import receiver_mesh as receiver_mesh
from ._distributed import row_sharding as row_sharding
from ._distributed import shard_map as shard_map
from ._edit import edit_factors as edit_factors
from ._edit import edit_objects as edit_objects
from ._edit import object_ids as object_ids
from ._errors import VlmfitError as VlmfitError
from ._face_samples import SHADOW_EPS as SHADOW_EPS
from ._face_samples import face_orders as face_orders
from ._face_samples import lattice_barycentrics as lattice_barycentrics
from ._face_samples import lattice_cell as lattice_cell
from ._face_samples import light_orders as light_orders
from ._face_samples import point_triangle_distance as point_triangle_distance
from ._face_samples import ragged_samples as ragged_samples
from ._face_samples import ragged_surface_points as ragged_surface_points
from ._face_samples import sample_barycentrics as sample_barycentrics
from ._face_samples import sample_points as sample_points
from ._face_samples import surface_points as surface_points
from ._face_samples import surface_reach as surface_reach
from ._form_factor import compiled_gradients_available as compiled_gradients_available
from ._form_factor import form_factor as form_factor
from ._form_factor import form_factor_autodiff as form_factor_autodiff
from ._form_factor import form_factor_components as form_factor_components
from ._form_factor import form_factor_pairs as form_factor_pairs
from ._gbuffer import GBuffer as GBuffer
from ._gbuffer import render_gbuffer as render_gbuffer
from ._grid import BOUNDS_TOL as BOUNDS_TOL
from ._grid import CombinedGrid as CombinedGrid
from ._grid import Grid as Grid
from ._grid import GridLoss as GridLoss
from ._grid import GridSuggestion as GridSuggestion
from ._grid import build_grid as build_grid
from ._grid import combine_grids as combine_grids
from ._grid import grid_energy_loss as grid_energy_loss
from ._grid import suggest_grid as suggest_grid
from ._grid_seed_kernel import seed_grid_kernel as seed_grid_kernel
from ._images import read_image as read_image
from ._images import tonemap as tonemap
from ._images import write_exr as write_exr
from ._images import write_png as write_png
from ._lights import DirectionalLight as DirectionalLight
from ._lights import PointLight as PointLight
from ._lights import SpotLight as SpotLight
from ._lights import light_irradiance as light_irradiance
from ._lights import light_position as light_position
from ._lights import lights_irradiance as lights_irradiance
from ._loader import load_scene as load_scene
from ._lost_process import LOST_PROCESS_STATUS as LOST_PROCESS_STATUS
from ._paint import PAINT_FILE as PAINT_FILE
from ._paint import export_paint_images as export_paint_images
from ._paint import load_paint_exposures as load_paint_exposures
from ._paint import paint_decode as paint_decode
from ._paint import paint_encode as paint_encode
from ._paint import paint_exposure as paint_exposure
from ._process_share import gather_shares as gather_shares
from ._process_share import process_share as process_share
from ._process_share import shared_gbuffer as shared_gbuffer
from ._process_share import shared_light_visibility as shared_light_visibility
from ._process_share import shared_reference as shared_reference
from ._ray_count import RayCounter as RayCounter
from ._ray_count import count_rays as count_rays
from ._raycast import RayCaster as RayCaster
from ._reference import ReferenceResult as ReferenceResult
from ._reference import cosine_directions as cosine_directions
from ._reference import hemisphere_uniforms as hemisphere_uniforms
from ._reference import render_reference as render_reference
from ._reference_files import check_reference_paths as check_reference_paths
from ._reference_files import relative_mc_error as relative_mc_error
from ._reference_files import write_reference as write_reference
from ._render import RenderResult as RenderResult
from ._render import render_blocks as render_blocks
from ._render import render_view as render_view
from ._render import vlm_face_radiance as vlm_face_radiance
from ._render_memory import RENDER_MEMORY_ENV as RENDER_MEMORY_ENV
from ._render_memory import RenderBlocks as RenderBlocks
from ._render_memory import available_memory as available_memory
from ._render_memory import render_memory_budget as render_memory_budget
from ._scene import Scene as Scene
from ._scenes_dir import scene_path as scene_path
from ._scenes_dir import scenes_dir as scenes_dir
from ._shading import face_irradiance as face_irradiance
from ._shading import shade_direct as shade_direct
from ._shading import shade_indirect as shade_indirect
from ._shading import vlm_radiance as vlm_radiance
from ._shading_model import LARGE_FACE_MODEL as LARGE_FACE_MODEL
from ._shading_model import REAL_SCENE_MODEL as REAL_SCENE_MODEL
from ._shading_model import SEED_MODEL as SEED_MODEL
from ._shading_model import SHADOWED_MODEL as SHADOWED_MODEL
from ._shading_model import ShadingModel as ShadingModel
from ._shading_model import model_of as model_of
from ._shading_model import no_shared_id as no_shared_id
from ._shading_model import shading_model as shading_model
from ._targets import load_target as load_target
from ._targets import load_weight as load_weight
from ._views import View as View
from ._views import load_views as load_views
from ._views import parse_view as parse_view
from ._views import save_views as save_views
from ._views import scene_view as scene_view
from ._visibility import light_visibility as light_visibility
from ._visibility import occlusion_samples as occlusion_samples
from ._visibility import shadow_ray_visibility as shadow_ray_visibility
from ._visibility import vlm_light_visibility as vlm_light_visibility
from ._visibility import vlm_occlusion as vlm_occlusion
from ._visibility import vlm_occlusion_pairs as vlm_occlusion_pairs
from ._vlm import MERGED_ID as MERGED_ID
from ._vlm import VLM as VLM
from ._vlm import unit_normals as unit_normals
from ._vlm_build import concat_vlms as concat_vlms
from ._vlm_build import cornell_vlm as cornell_vlm
from ._vlm_build import lattice_subdivide as lattice_subdivide
from ._vlm_build import subdivide_triangles as subdivide_triangles
from ._vlm_build import variation_split as variation_split
from ._vlm_build import vlm_from_scene as vlm_from_scene
from ._vlm_build import weld as weld
from ._vlm_io import load_vlm as load_vlm
from ._vlm_io import save_vlm as save_vlm
from ._xla_cache import enable_compilation_cache as enable_compilation_cache

try:
    __version__ = version("vlmfit")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0"
