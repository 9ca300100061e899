"""Staged IK retargeting: skeleton -> kinematic convention -> hands, arms, wrist refinement,
neck/waist, guard and smooth.

``retarget_skeleton(skel, emb, config) -> Labels`` (offline batch) and ``Retargeter`` (streaming)
live in :mod:`h2h.retarget.retargeter`; import them from there (kept lazy so ``import h2h`` stays
light).
"""
