"""The public surface: `vlmfit` exports exactly the names a user of the library needs
(adding one is a decision, made here), each documented; what the sibling packages need
beside them is in `vlmfit.internal`, not at the top level."""

from __future__ import annotations

import inspect

import vlmfit

PUBLIC = {
    # errors
    "VlmfitError",
    # scenes, lights and views
    "Scene", "load_scene", "cornell_box", "Camera", "PointLight", "SpotLight",
    "DirectionalLight", "View", "load_views", "save_views", "scene_view", "scene_path",
    "scenes_dir",
    # the VLM and its files, artist edits
    "VLM", "MERGED_ID", "load_vlm", "save_vlm", "vlm_from_scene", "cornell_vlm",
    "edit_objects", "object_ids", "export_paint_images", "load_paint_exposures",
    # the form factor
    "form_factor", "compiled_gradients_available",
    # shading
    "ShadingModel", "SEED_MODEL", "SHADOWED_MODEL", "REAL_SCENE_MODEL", "LARGE_FACE_MODEL",
    "shading_model", "model_of", "vlm_radiance", "vlm_face_radiance", "shade_direct",
    "shade_indirect", "render_view", "RenderResult", "render_blocks", "render_memory_budget",
    # visibility
    "light_visibility", "vlm_occlusion", "vlm_occlusion_pairs", "render_gbuffer", "GBuffer",
    # the candidate grid
    "Grid", "build_grid", "suggest_grid", "grid_energy_loss",
    # references and images
    "render_reference", "ReferenceResult", "write_reference", "read_image", "write_exr",
    "write_png", "tonemap", "load_target",
    # several devices and processes, the compilation cache
    "initialize_distributed", "receiver_mesh", "enable_compilation_cache",
    # the namespace of what the sibling packages need
    "internal",
}


def test_vlmfit_exports_exactly_the_public_names():
    names = {n for n in dir(vlmfit) if not n.startswith("_")}
    assert names == PUBLIC, (f"new: {sorted(names - PUBLIC)}; gone: {sorted(PUBLIC - names)}")
    assert 40 <= len(PUBLIC) <= 70


def test_every_public_name_is_documented():
    undocumented = [n for n in PUBLIC - {"internal"}
                    if (inspect.isclass(getattr(vlmfit, n)) or callable(getattr(vlmfit, n)))
                    and not inspect.getdoc(getattr(vlmfit, n))]
    assert not undocumented, undocumented


def test_internal_names_are_not_public():
    internal = {n for n in dir(vlmfit.internal) if not n.startswith("_")}
    assert internal and not internal & (PUBLIC - {"internal"})
    assert "shard_map" in internal and "face_orders" in internal
