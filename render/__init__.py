"""render: the real-time moderngl renderer for Virtual Light Meshes.

Deferred shading with OpenGL 4.3 (headless EGL by default): a G-buffer pass, shadow maps
for the real lights, phase 1 (VLM face radiance, uploaded or on the GPU) and a lighting
pass with direct light and the VLM's indirect light (exact clipped form factor, id
exclusion, optional candidate grid). Shaders are `.glsl` files in `render/shaders/`.
The shading model (`model=`, :class:`vlmfit.ShadingModel`, default the seed's) adds
phase-1 quadrature (or, for the real model, per-face sample orders, its phase 1 then
from the JAX model), exclusion by visibility (no id test) and, for the shadowed and
real models, indirect shadows: the ray-cast model's own rays against the scene's
triangles through a SAH BVH in SSBOs (any scene size; `vlm_shadow_method="exact"` or
`"auto"`), or one hemicube distance map per VLM face sample (`"hemicube"`, rendered once
per VLM upload). The large model's indirect shadows (per-face occlusion orders,
form-factor weights, slack, the keep split, the coarse pass) run on the exact rays only.

- :func:`render_frame`: one frame, `(H, W, 3)` float32.
- :func:`render_image`: one image from either backend (JAX model or GL), `vlmfit render`.
- :class:`Renderer`: GL resources for repeated frames (benchmark, viewer).
- :func:`hemicube_bytes`: GPU memory of the shadowed model's hemicubes.
- :func:`build_bvh`: the flat BVH of the exact indirect shadows (numpy, on the host).
- :func:`create_context`: a headless context, or one clear error saying what to install.
- :class:`Display`: tone-mapped output and the VLM wireframe for a window (the viewer).
- :func:`run_viewer`: the interactive viewer (`vlmfit view`), with its parts
  :class:`ViewerState` (keys), :class:`OrbitCamera` (mouse) and :class:`VlmWatcher`
  (live reload of a VLM file); :class:`ViewerResult` is what a session returns.
"""

from ._bvh import build_bvh as build_bvh
from ._context import check_context as check_context
from ._context import create_context as create_context
from ._display import Display as Display
from ._hemicubes import hemicube_bytes as hemicube_bytes
from ._orbit import OrbitCamera as OrbitCamera
from ._recolor import recolor as recolor
from ._render_image import render_image as render_image
from ._renderer import Renderer as Renderer
from ._renderer import render_frame as render_frame
from ._viewer import ViewerResult as ViewerResult
from ._viewer import ViewerState as ViewerState
from ._viewer import pick_object as pick_object
from ._viewer import press_keys as press_keys
from ._viewer import run_viewer as run_viewer
from ._viewer_edit import EDIT_KEYS as EDIT_KEYS
from ._viewer_edit import ViewerEdit as ViewerEdit
from ._watcher import VlmWatcher as VlmWatcher
