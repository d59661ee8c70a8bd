"""Calibration of the rig (issue 19, thesis ch. 2-3), each method scored against railcert's ground truth.

- :mod:`.intrinsics`: intrinsics with OpenCV from chessboard or circle-grid views (§2.1-2.2).
- :mod:`.common`: the error, the reprojection-error gate, pose errors and the OSDaR23/raillabel file.

Application layer (``docs/ARCHITECTURE.md``, "Layers and what each may import").
"""
