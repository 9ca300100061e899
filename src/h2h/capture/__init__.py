"""Sessions (session.yaml), calibration files and importers, ChArUco calibration, and video decoding.

Modules (import what you use; nothing heavy is imported here):

- :mod:`h2h.capture.calibration`: ``CameraCalibration``, ``Calibration`` (native TOML).
- :mod:`h2h.capture.importers`: ``import_qualisys``, ``import_pose2sim``, ``import_anipose``,
  ``import_calibration``, ``fit_image_sizes``.
- :mod:`h2h.capture.charuco`: ``CharucoBoard``, ``render_board_views``, ``calibrate_charuco``.
- :mod:`h2h.capture.video`: ``VideoInfo``, ``probe``, ``VideoReader``, ``timestamps``, ``align_streams``.
- :mod:`h2h.capture.session`: ``check_session``, ``align_session``, ``with_offsets`` (the ``Session``
  value itself is :mod:`h2h.artifacts.session`).
"""
