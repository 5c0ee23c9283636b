"""Real light sources: point, spot and directional.

Units: a point or spot light's `intensity` is RGB radiant intensity in W/sr; a
directional light's `irradiance` is RGB irradiance in W/m^2 on a surface facing it.
`direction` of a spot light is where it points; of a directional light, the direction
the light *travels* (from the light towards the scene). Angles are radians.

All functions are pure JAX and differentiable in the receivers' positions and normals.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from vlmfit._errors import VlmfitError


def _vec3(x, name) -> np.ndarray:
    a = np.asarray(x, np.float32).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise VlmfitError(f"light {name} must be 3 finite numbers, got {x!r}")
    return a


def _unit(x, name) -> np.ndarray:
    a = _vec3(x, name)
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise VlmfitError(f"light {name} has zero length")
    return (a / n).astype(np.float32)


def _nonneg(x, name) -> np.ndarray:
    a = _vec3(x, name)
    if np.any(a < 0):
        raise VlmfitError(f"light {name} must be non-negative, got {list(map(float, a))}")
    return a


class PointLight(eqx.Module):
    """An isotropic point light: `position (3,)` metres, `intensity (3,)` W/sr."""

    position: np.ndarray
    intensity: np.ndarray

    def __init__(self, position, intensity=(0.5, 0.5, 0.5)):
        self.position = _vec3(position, "position")
        self.intensity = _nonneg(intensity, "intensity")


class SpotLight(eqx.Module):
    """A spot light: full intensity inside `inner_angle`, zero outside `outer_angle`
    (half-angles from `direction`, radians), smoothstep in `cos` between them."""

    position: np.ndarray
    direction: np.ndarray
    intensity: np.ndarray
    inner_angle: float = eqx.field(static=True)
    outer_angle: float = eqx.field(static=True)

    def __init__(self, position, direction, intensity=(1.0, 1.0, 1.0),
                 inner_angle=np.radians(20.0), outer_angle=np.radians(30.0)):
        self.position = _vec3(position, "position")
        self.direction = _unit(direction, "direction")
        self.intensity = _nonneg(intensity, "intensity")
        self.inner_angle = float(inner_angle)
        self.outer_angle = float(outer_angle)
        if not (0.0 <= self.inner_angle <= self.outer_angle < np.pi):
            raise VlmfitError("spot light needs 0 <= inner_angle <= outer_angle < 180 degrees")


class DirectionalLight(eqx.Module):
    """A distant light travelling along `direction (3,)` with RGB `irradiance` W/m^2."""

    direction: np.ndarray
    irradiance: np.ndarray

    def __init__(self, direction, irradiance=(1.0, 1.0, 1.0)):
        self.direction = _unit(direction, "direction")
        self.irradiance = _nonneg(irradiance, "irradiance")


Light = PointLight | SpotLight | DirectionalLight


def light_position(light: Light, far: float = 1e4) -> np.ndarray:
    """Where shadow rays aim: the light's position, or a point `far` metres up-stream."""
    if isinstance(light, DirectionalLight):
        return -np.asarray(light.direction) * far
    return np.asarray(light.position)


def spot_falloff(cos_angle, inner_angle: float, outer_angle: float):
    """Smoothstep from `cos(outer)` (0) to `cos(inner)` (1); any shape."""
    c_in, c_out = np.cos(inner_angle), np.cos(outer_angle)
    width = max(c_in - c_out, 1e-6)
    t = jnp.clip((cos_angle - c_out) / width, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def light_irradiance(light: Light, points, normals):
    """Unshadowed irradiance from one light.

    **Arguments:** `points (N, 3)`, `normals (N, 3)` unit, world space.

    **Returns:** `(N, 3)` RGB irradiance, W/m^2.
    """
    points = jnp.asarray(points)
    normals = jnp.asarray(normals)
    if isinstance(light, DirectionalLight):
        cos = jnp.maximum(-(normals @ jnp.asarray(light.direction)), 0.0)
        return cos[:, None] * jnp.asarray(light.irradiance)[None, :]
    d = jnp.asarray(light.position)[None, :] - points
    d2 = jnp.sum(d * d, axis=-1)
    ok = d2 > 1e-12
    d2s = jnp.where(ok, d2, 1.0)
    inv = jnp.where(ok, 1.0 / jnp.sqrt(d2s), 0.0)
    cos = jnp.maximum(jnp.sum(d * normals, axis=-1) * inv, 0.0)
    e = jnp.where(ok, cos / d2s, 0.0)
    if isinstance(light, SpotLight):
        cos_spot = -jnp.sum(d * jnp.asarray(light.direction)[None, :], axis=-1) * inv
        e = e * spot_falloff(cos_spot, light.inner_angle, light.outer_angle)
    return e[:, None] * jnp.asarray(light.intensity)[None, :]


def lights_irradiance(lights, points, normals, visibility=None):
    """Irradiance from several lights, optionally shadowed.

    **Arguments:**

    - `lights`: a sequence of lights.
    - `points (N, 3)`, `normals (N, 3)`.
    - `visibility`: optional `(N, L)` in `[0, 1]`, one column per light (1 = lit); from
      :func:`vlmfit.light_visibility` (shadow rays). `None` means unshadowed.

    **Returns:** `(N, 3)` RGB irradiance, W/m^2.
    """
    points = jnp.asarray(points)
    total = jnp.zeros(points.shape[:-1] + (3,), points.dtype)
    for k, light in enumerate(lights):
        e = light_irradiance(light, points, normals)
        if visibility is not None:
            e = e * jnp.asarray(visibility)[:, k : k + 1]
        total = total + e
    return total
