"""Work over several devices and processes: receiver meshes and row sharding, each
process's share of the host work, and lost-process detection.

Modules (their public names are re-exported by :mod:`vlmfit`):

- :mod:`.distributed`: Many devices and hosts through JAX's own runtime: a 1-D device mesh
  over receivers.
- :mod:`.lost_process`: A lost process stops the others with one `error:` line, not JAX's
  abort.
- :mod:`.process_share`: Host work split over processes: each casts and traces its share,
  all get the whole.
"""
