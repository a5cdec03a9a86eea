"""Pose estimation from face landmarks, depth and carrier geometry, and its validity checks.

- ``settings``: PoseSettings, ValiditySettings (config sections ``pose``, ``validity``);
- ``estimator``: PoseEstimator gathers the evidence (``face``, ``plane``, ``edges``, ``regions``,
  ``pnp``, ``neighbours``) and ``fuse`` combines it into a pose with its uncertainty;
- ``validity``: ``judge`` turns the evidence into a result code (VALID only when every check passes);
- ``paper``: the study's positioning, for comparison; ``oracle``: ground-truth landmarks for tests;
- ``scoring``, ``report``: what ``carrier-appliance eval`` prints.
The pipeline that strings detector, pose and validity together is ``appliance.pipeline``.
"""
