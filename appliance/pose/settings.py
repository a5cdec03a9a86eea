"""Thresholds of the pose estimator and of the validity checks (config sections `pose`, `validity`).

Kept apart from the estimator so that configuration can be validated (and
documented) without importing numpy-heavy code. Every threshold that decides
whether a pose is reported VALID lives in ``ValiditySettings``: a wrong valid
pose drives forks into a pallet, so the defaults err towards refusing.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PoseSettings(_Settings):
    """How depth, offset and yaw are estimated from landmarks, depth and carrier geometry."""

    reference_region_shrink_mm: float = Field(
        10.0, ge=0, le=100,
        description="Each catalogue reference region is shrunk by this much on every side before its depth "
                    "pixels are used, so that landmark error and depth edge blur do not pull in background, mm.")
    min_valid_depth_mm: float = Field(
        200.0, ge=0, description="Depth pixels nearer than this are ignored (D455 minimum range), mm.")
    max_valid_depth_mm: float = Field(
        8000.0, gt=0, description="Depth pixels farther than this are ignored, mm.")
    plane_ransac_iterations: int = Field(
        64, ge=1, le=10000, description="RANSAC iterations of the front-face plane fit.")
    plane_inlier_distance_mm: float = Field(
        12.0, gt=0, le=200, description="A depth point within this distance of a candidate plane is an inlier, mm.")
    plane_max_points: int = Field(
        4000, ge=50, le=1_000_000,
        description="At most this many reference-region points go into the plane fit (evenly subsampled).")
    edge_refinement: bool = Field(
        True, description="Refine the landmarks along the face's depth edges before estimating the pose.")
    edge_search_mm: float = Field(
        40.0, gt=0, le=500, description="Edge refinement searches this far either side of each face edge, mm.")
    pnp_cross_check: bool = Field(
        True, description="Also solve the pose from the landmarks alone (PnP) and compare it with the depth "
                          "estimate; their disagreement is checked by validity.max_disagreement_*.")
    random_seed: int = Field(
        0, ge=0, description="Seed of the RANSAC sampler, so that the same frame gives the same pose.")

    @model_validator(mode="after")
    def _depth_range(self) -> PoseSettings:
        if self.min_valid_depth_mm >= self.max_valid_depth_mm:
            raise ValueError("min_valid_depth_mm must be below max_valid_depth_mm")
        return self


class ValiditySettings(_Settings):
    """Checks a pose must pass to be reported VALID; failing one gives LOW_CONFIDENCE or NO_CARRIER."""

    min_landmark_confidence: float = Field(
        0.5, ge=0, le=1, description="Every one of the four landmarks needs at least this confidence (0..1).")
    face_width_tolerance_mm: float = Field(
        40.0, ge=0, description="The measured face width may differ from the catalogue's by this much, mm "
                                "(the larger of this and face_width_tolerance_pct applies).")
    face_width_tolerance_pct: float = Field(
        5.0, ge=0, le=100, description="The same, in % of the catalogue face width.")
    face_height_tolerance_mm: float = Field(
        30.0, ge=0, description="The measured face height may differ from the catalogue's by this much, mm "
                                "(the larger of this and face_height_tolerance_pct applies).")
    face_height_tolerance_pct: float = Field(
        10.0, ge=0, le=100, description="The same, in % of the catalogue face height.")
    max_plane_residual_mm: float = Field(
        15.0, gt=0, description="RMS distance of the plane-fit inliers from the fitted face plane, at most, mm.")
    min_inlier_share: float = Field(
        0.6, ge=0, le=1, description="Share of reference-region depth points that are plane inliers, at least (0..1).")
    min_depth_coverage: float = Field(
        0.3, ge=0, le=1,
        description="Share of reference-region pixels that have a depth value, at least (0..1); "
                    "below this the frame has too many stereo dropouts.")
    max_disagreement_mm: float = Field(
        30.0, gt=0, description="Largest allowed difference in depth or offset between independent "
                                "estimates (depth plane vs. PnP), mm.")
    max_disagreement_deg: float = Field(
        3.0, gt=0, description="Largest allowed yaw difference between independent estimates, degrees.")
    min_separation_mm: float = Field(
        100.0, ge=0,
        description="Two carriers side by side whose face centres are closer than this to the expected position "
                    "difference cannot be told apart: the answer is LOW_CONFIDENCE rather than a guess, mm.")
