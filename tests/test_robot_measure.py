"""Dimensions measured from the model files match the paper's PrimeU numbers within +-0.3 cm."""

from __future__ import annotations

import json

import pytest

from h2h.embodiment import load_primeu
from h2h.embodiment.measure import HUMAN_ANSUR_CM, PAPER_PRIMEU_CM, measure_mjcf


def test_measurements_within_tolerance():
    meas = measure_mjcf(load_primeu().mjcf_path)
    for key, target in PAPER_PRIMEU_CM.items():
        assert abs(getattr(meas, key) - target) <= 0.3, (key, getattr(meas, key), target)
    assert meas.per_side["left"] == meas.per_side["right"]  # mirror symmetric


def test_cli_measure_and_info_json(capsys):
    from h2h.cli.main import main

    assert main(["robot", "measure", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(PAPER_PRIMEU_CM) <= set(out) and out["human"] == HUMAN_ANSUR_CM
    for k in HUMAN_ANSUR_CM:
        assert out["ratio"][k] == pytest.approx(out[k] / HUMAN_ANSUR_CM[k], abs=1e-3)
    assert main(["robot", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["dof"] == 60 and len(info["action_order"]) == 60 and len(info["sites"]) == 24
    assert set(info["groups"]) == {"left_arm", "left_hand", "neck", "waist", "right_arm", "right_hand"}


def test_cli_render_writes_front_and_side(tmp_path):
    import cv2

    from h2h.cli.main import main

    out = tmp_path / "robot.png"
    assert main(["robot", "render", "--out", str(out), "--width", "160", "--height", "180"]) == 0
    img = cv2.imread(str(out))
    assert img.shape == (180, 320, 3) and img.std() > 10


def test_renderer_poses_change_the_image_and_bad_names_fail():
    import numpy as np

    from h2h.errors import UnknownNameError
    from h2h.replay.render import FreeCamera, SceneRenderer

    emb = load_primeu()
    with SceneRenderer(emb.scene_path, emb.action_order, 128, 96) as r:
        a = r.render(emb.keyframes["home"], "front")
        q = emb.keyframes["home"].copy()
        q[emb.group_indices("left_arm")[0]] = -2.5  # raise the left arm
        b = r.render(q, "front")
        c = r.render(None, FreeCamera())
        assert a.shape == b.shape == c.shape == (96, 128, 3)
        assert np.abs(a.astype(int) - b).mean() > 0.5
        with pytest.raises(UnknownNameError, match="front"):
            r.render(None, "top")


def test_cli_build_into_a_folder_matches_the_checked_in_files(tmp_path, capsys):
    from h2h.cli.main import main
    from h2h.embodiment.generate import GENERATED_FILES, PRIMEU_DIR

    assert main(["robot", "build", "--out", str(tmp_path), "--json"]) == 0
    written = json.loads(capsys.readouterr().out)["written"]
    assert sorted(written) == sorted(GENERATED_FILES)
    for name in GENERATED_FILES:
        assert (tmp_path / name).read_text() == (PRIMEU_DIR / name).read_text()
    assert main(["robot", "render", "--out", str(tmp_path / "x.png"), "--views", "front,top"]) == 1
