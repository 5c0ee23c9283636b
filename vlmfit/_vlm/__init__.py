"""The Virtual Light Mesh and its files: the VLM module, building VLMs from scenes,
PLY and glTF files, artist edits and paint-over images.

Modules (their public names are re-exported by :mod:`vlmfit`):

- :mod:`.build`: Making VLMs from scene geometry (subtractive creation, seed 3.7) and by
  hand.
- :mod:`.edit`: Per-object artist edits of a VLM: bounce gain and tint.
- :mod:`.files`: Reading and writing VLMs: PLY (Blender, MeshLab and Houdini open it), or
  glTF 2.0 by extension (`.glb`/`.gltf`; the layout is in :mod:`vlmfit._vlm.gltf`).
- :mod:`.gltf`: Reading and writing VLMs as glTF 2.0 (`.glb` binary, `.gltf` with an
  embedded buffer).
- :mod:`.paint`: Images for painting: an indirect image exported for an image editor, and
  the painted file linearised back into a fit target.
- :mod:`.vlm`: The Virtual Light Mesh: a triangle mesh whose faces are one-sided diffuse
  lights.
"""
