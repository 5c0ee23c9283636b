"""Rays: the embree ray caster, shadow and occlusion rays (real lights, indirect
shadows of VLM faces), face samples and the ray-cast G-buffer.

Modules (their public names are re-exported by :mod:`vlmfit`):

- :mod:`.face_samples`: Sample points on VLM faces: the quadrature of phase 1 and the
  targets of indirect shadow rays.
- :mod:`.gbuffer`: G-buffers by ray casting through a pinhole camera.
- :mod:`.occlusion_pairs`: Which receiver-face pairs deserve a full occlusion estimate.
- :mod:`.ray_count`: Counting the rays a scene casts: a wrapper around its ray caster
  (benchmarks, tests).
- :mod:`.raycast`: Ray casting against scene triangles: embree (via embreex) when available.
- :mod:`.visibility`: Shadow rays: real-light visibility for receivers and for VLM faces.
"""
