"""The exact clipped polygon form factor (Lambert / Baum et al. 1989, seed Eq. 3.1):
the JAX forward pass, its derivatives, and the compiled CPU derivative kernel.

Modules (the public names are re-exported by :mod:`vlmfit`):

- :mod:`.form_factor`: The exact point-to-triangle form factor, clipped at the receiver's
  horizon.
- :mod:`.grad`: Hand-derived partial derivatives of the clipped form factor (reverse pass
  of `_kernel`).
- :mod:`.kernel`: Pair kernel of the clipped form factor (see
  :mod:`vlmfit._formfactor.form_factor`): float32-cheap `atan2`, `rsqrt` and reciprocals
  that XLA CPU fuses, and the structure-of-arrays kernel.
- :mod:`.native`: The form factor's vertex partials as a compiled CPU kernel (XLA FFI
  custom call).
"""
