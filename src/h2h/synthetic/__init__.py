"""Every synthetic generator of h2h, in one package. Everything made here is labelled synthetic.

- :mod:`.capture`: scripted demonstrators, their cameras, 2D keypoints and sessions;
- :mod:`.scene_render`: a MuJoCo-rendered synthetic demonstrator (videos);
- :mod:`.video`: small test videos with chosen timestamps;
- :mod:`.robot_domain`: robot-domain joint trajectories and datasets;
- :mod:`.robot_roundtrip`: robot trajectories and the human skeletons their FK implies
  (retargeting round trips);
- :mod:`.human_labels`: synthetic demonstrators retargeted to robot labels;
- :mod:`.policy_chunks`: chunk datasets and LeRobot datasets for PhysDex tests (imports torch).
"""
