"""The uniform candidate grid (seed ch. 4): cell queries, energy loss, and the builders.

Modules (their public names are re-exported by :mod:`vlmfit`):

- :mod:`.grid`: The candidate grid (seed chapter 4): a uniform 3D grid whose cells list the
  VLM faces that may light points inside them.
- :mod:`.seed_kernel`: The seed grid builder's kernel on a subset of cells, compiled ahead:
  for benchmarks.
- :mod:`.build`: Builders of the candidate grid (seed 4.2).
"""
