"""Scenes and what lights and sees them: the scene mesh and its loader, the embedded
Cornell box, cameras, real lights, views files and the scenes folder.

Modules (the public names are re-exported by :mod:`vlmfit`):

- :mod:`.camera`: Pinhole camera.
- :mod:`.cornell`: The embedded default scene: the Cornell box from Cornell's published
  measurements.
- :mod:`.lights`: Real light sources: point, spot and directional.
- :mod:`.loader`: Scene files: OBJ (with MTL), PLY and glTF/GLB through trimesh.
- :mod:`.scene`: The scene: real geometry that is seen, shaded and ray-cast.
- :mod:`.scenes_dir`: Where the test scenes live: one folder, named by `VLMFIT_SCENES`.
- :mod:`.views`: Views: a camera plus a set of real lights, read from and written to JSON.
"""
