"""The staged IK units (Eq. ``part_ik``): hands, arms, wrist refinement, neck and waist."""
