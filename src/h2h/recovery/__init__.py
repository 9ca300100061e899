"""3D motion recovery: triangulation, monocular fallback, temporal filtering, bone-length consistency, skeleton.npz."""
