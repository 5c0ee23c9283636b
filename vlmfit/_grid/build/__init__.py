"""Builders of the candidate grid (seed 4.2).

- :mod:`._exact`: the exact candidate test (does a face's active hemisphere meet a
  cell?) and the priority used when a cell overflows, as elementwise JAX; both builders
  call exactly these, so their lists are bit-identical.
- :mod:`._lights`: the per-face parameters the builders read.
- :mod:`._seed`: the seed's brute-force builder (`method="seed"`): every cell tests
  every light, then a per-cell `top_k`.
- :mod:`._fast`: the fast tiled builder (`method="fast"`), same lists and counts, in
  stages around one frozen :class:`BuildContext` (:mod:`._context`): (light, tile)
  pairs and tile thresholds (:mod:`._tiles`, with the conservative node tests of
  :mod:`._nodes`), subtile pruning (:mod:`._subtiles`), exact counts of what the
  pruning keeps out of the lists (:mod:`._counts`), and the selection's keys and host
  sort (:mod:`._select`, :mod:`._host_sort`; its keys and row passes compiled where a
  C++ compiler works, :mod:`._rows_native`).

A cell's list holds its `capacity` candidates of largest priority, ties to the lower
face index, in that order; its count is its number of candidates before truncation.
"""

from vlmfit._grid.build._context import BuildContext as BuildContext
from vlmfit._grid.build._fast import build_fast as build_fast
from vlmfit._grid.build._fast import default_tile as default_tile
from vlmfit._grid.build._lights import light_params as light_params
from vlmfit._grid.build._seed import build_seed as build_seed
from vlmfit._grid.build._seed import seed_args as seed_args
from vlmfit._grid.build._seed import seed_jit as seed_jit
