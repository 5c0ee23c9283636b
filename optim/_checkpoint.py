"""Checkpoints of a fit: the parameter arrays plus a little JSON metadata in one `.npz`,
written atomically (:func:`vlmfit.internal.atomic_write_bytes`): a crash or Ctrl-C during the
write leaves the previous checkpoint intact."""

from __future__ import annotations

import io
import json
import os

import numpy as np

from vlmfit import VlmfitError
from vlmfit.internal import atomic_write_bytes, is_writer


def save_checkpoint(path: str, params: dict, meta: dict) -> str:
    """Write `params` (dict of arrays) and `meta` (JSON-able dict) to `path` (only on
    process 0 when several processes fit together: :func:`vlmfit.internal.is_writer`)."""
    if not is_writer():
        return path
    buf = io.BytesIO()
    arrays = {f"param__{k}": np.asarray(v) for k, v in params.items()}
    np.savez(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
    atomic_write_bytes(path, buf.getvalue())
    return path


def load_checkpoint(path: str) -> tuple[dict, dict]:
    """Read `(params, meta)` from :func:`save_checkpoint`'s file."""
    if not os.path.isfile(path):
        raise VlmfitError(f"checkpoint not found: {path}")
    try:
        with np.load(path) as z:
            meta = json.loads(bytes(z["__meta__"]).decode())
            params = {k[len("param__"):]: np.array(z[k]) for k in z.files
                      if k.startswith("param__")}
    except (OSError, ValueError, KeyError) as exc:
        raise VlmfitError(f"{path}: not a readable checkpoint ({exc})") from exc
    return params, meta
