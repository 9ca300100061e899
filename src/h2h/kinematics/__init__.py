"""Forward kinematics (numpy, batched; torch, differentiable), site Jacobians and SO(3)/quaternion utilities."""
