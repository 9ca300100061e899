"""Generic code knows no robot: no PrimeU joint, link or site name (beyond the site contract every
robot shares) and no robot name appears in retarget/, replay/, dataset/, tokenizer/ or policy/."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import yaml

import h2h

ROOT = Path(h2h.__file__).parent
GENERIC_PACKAGES = ("retarget", "replay", "dataset", "tokenizer", "policy")
ROBOT_NAMES = ("primeu", "wuji", "brainco", "unitree", "g1_brainco")
#: Semantic site names every embodiment provides (docs/CONTRACTS.md): generic code may use them.
CONTRACT_SITES = {"pelvis", "torso", "head", "ego_camera"} | {
    f"{s}_{p}"
    for s in ("left", "right")
    for p in ("shoulder", "elbow", "wrist", "palm", "wrist_camera", "thumb_tip", "index_tip",
              "middle_tip", "ring_tip", "little_tip")
}  # fmt: skip


def primeu_names() -> set[str]:
    folder = ROOT / "robots" / "primeu"
    emb = yaml.safe_load((folder / "embodiment.yaml").read_text())
    names = set(emb["action_order"]) | set(emb["sites"]) | {s["link"] for s in emb["sites"].values()}
    urdf = ET.parse(folder / "primeu.urdf").getroot()
    names |= {e.get("name") for e in urdf.findall("link")} | {e.get("name") for e in urdf.findall("joint")}
    return names - CONTRACT_SITES


def _sources():
    for pkg in GENERIC_PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def test_no_primeu_joint_link_or_site_name_in_generic_code():
    names = primeu_names()
    assert "left_finger1_joint1" in names and "neck_yaw_joint" in names  # the list is real
    pattern = re.compile(r"\b(" + "|".join(sorted(map(re.escape, names), key=len, reverse=True)) + r")\b")
    hits = {
        f"{p.relative_to(ROOT)}:{i + 1}": m.group(1)
        for p in _sources()
        for i, line in enumerate(p.read_text().splitlines())
        if (m := pattern.search(line))
    }
    assert not hits, f"robot-specific names in generic code: {hits}"


def test_no_robot_name_in_generic_code():
    pattern = re.compile("|".join(ROBOT_NAMES), re.IGNORECASE)
    hits = [
        f"{p.relative_to(ROOT)}:{i + 1}"
        for p in _sources()
        for i, line in enumerate(p.read_text().splitlines())
        if pattern.search(line)
    ]
    assert not hits, f"robot names in generic code: {hits}"


def test_the_check_catches_a_planted_name(tmp_path):
    names = primeu_names()
    line = 'idx = emb.joint_index("left_finger1_joint1")'
    assert any(re.search(rf"\b{re.escape(n)}\b", line) for n in names)
