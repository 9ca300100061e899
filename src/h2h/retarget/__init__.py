"""Staged IK retargeting: skeleton -> kinematic convention -> hands, arms, wrist refinement, neck/waist, guard and smooth."""
