"""`vlmfit generate --resume`: a generate run continues its own fit from `DIR/checkpoint.npz`
(the steps already taken count), and a checkpoint of another VLM is refused in one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

import optim
import vlmfit
from app.cli import main

SIZE = 12
ARGS = ["--budget", "16", "--spp", "8", "--pixels", "32", "--solver", "adam",
        "--fallback", "none", "--tol", "1e-12", "--checkpoint-every", "2"]


@pytest.fixture(scope="module")
def views_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("resume") / "views.json"
    vlmfit.save_views(optim.cornell_views(SIZE)[0][:2], str(path))
    return str(path)


def _summary(out):
    return json.loads((out / "summary.json").read_text())


def test_generate_resume_continues_the_fit(views_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["generate", "--views", views_file, *ARGS, "--steps", "4",
                 "--out", str(out)]) == 0
    first = _summary(out)
    params, meta = optim.load_checkpoint(str(out / "checkpoint.npz"))
    assert meta["step"] == 4 and len(meta["losses"]) == 5
    assert main(["generate", "--views", views_file, *ARGS, "--steps", "6", "--resume",
                 "--out", str(out)]) == 0
    second = _summary(out)
    assert second["fit"]["steps"] == 6 and len(second["losses"]) == 7
    # the resumed run starts where the first stopped: same references, same first losses
    np.testing.assert_allclose(second["losses"][:5], first["losses"], rtol=1e-6)
    assert second["fit"]["best_loss"] <= first["fit"]["best_loss"]
    assert vlmfit.load_vlm(str(out / "vlm.ply")).validate().num_faces == 16
    capsys.readouterr()


def test_generate_resume_refuses_another_vlms_checkpoint(views_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["generate", "--views", views_file, *ARGS, "--steps", "2",
                 "--out", str(out)]) == 0
    before = (out / "vlm.ply").read_bytes()
    capsys.readouterr()
    args = [a if a != "16" else "20" for a in ARGS]  # another budget: another VLM
    rc = main(["generate", "--views", views_file, *args, "--steps", "4", "--resume",
               "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]  # after the fit's progress bar
    assert err.startswith("error:") and "checkpoint does not match" in err
    assert (out / "vlm.ply").read_bytes() == before  # nothing the user had is lost
