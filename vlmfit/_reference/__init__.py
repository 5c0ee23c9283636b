"""Reference images and image files: the one-bounce path tracer, reference files,
fit targets and EXR / PNG input and output.

Modules (their public names are re-exported by :mod:`vlmfit`):

- :mod:`.files`: The files of a reference rendering (`vlmfit reference`): linear EXRs, a
  tonemapped PNG beside each image, the per-pixel standard error and the G-buffer.
- :mod:`.images`: Image files through OpenImageIO: linear float EXR, tonemapped sRGB PNG.
- :mod:`.reference`: One-bounce diffuse reference renderer (Monte Carlo, embree ray
  casting).
- :mod:`.targets`: Artist targets: indirect-lighting images made elsewhere, for a view's
  camera.
"""
