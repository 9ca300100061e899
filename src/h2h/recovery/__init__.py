"""3D motion recovery: triangulation, monocular fallback, temporal filtering, bone lengths, skeleton.npz."""
