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
    plane_search_envelope_factor: float = Field(
        2.0, ge=1, le=20,
        description="The face plane is searched only where a carrier within this many placement envelopes of the "
                    "expected pose can stand (yaw and depth), so that the floor or an occluder far in front cannot "
                    "take the fit from a partly hidden face. A carrier beyond that is answered NO_CARRIER, within it "
                    "but outside the envelope OUT_OF_RANGE.")
    plane_inlier_distance_mm: float = Field(
        12.0, gt=0, le=200, description="A depth point within this distance of a candidate plane is an inlier, mm.")
    plane_max_points: int = Field(
        4000, ge=50, le=1_000_000,
        description="At most this many reference-region points go into the plane fit (evenly subsampled).")
    edge_refinement: bool = Field(
        True, description="Locate the face's side edges on depth and colour (sub-pixel) for the lateral offset; "
                          "off: the landmarks alone give it (less accurate).")
    edge_search_mm: float = Field(
        40.0, gt=0, le=500, description="Edge refinement searches this far either side of each face edge, mm.")
    pnp_cross_check: bool = Field(
        True, description="Also solve the pose from the landmarks alone (PnP) and compare it with the depth "
                          "estimate; their disagreement is checked by validity.max_disagreement_*, and corners "
                          "from which PnP finds no pose at all refuse.")
    random_seed: int = Field(
        0, ge=0, description="Seed of the RANSAC sampler, so that the same frame gives the same pose.")
    face_mask_margin_px: float = Field(
        2.0, ge=0, le=20,
        description="Face pixels used for the plane fit keep this far (pixels, on top of reference_region_shrink_mm "
                    "for reference regions) from every hole and border of the solid face, so that landmark error "
                    "and depth edge blur do not pull in background.")
    max_grid_pixels: int = Field(
        12000, ge=500, le=1_000_000,
        description="The face's bounding box is sampled on a regular grid of at most this many pixels (bounds the "
                    "time per frame on near carriers).")
    depth_noise_at_1m_mm: float = Field(
        2.0, gt=0, le=100,
        description="Expected depth noise (one sigma) at 1 m; stereo noise grows with the square of the distance. "
                    "Sets the plane inlier band and the residual limit, not the reported uncertainty "
                    "(that comes from the measured residuals), mm.")
    plane_inlier_sigmas: float = Field(
        3.0, gt=0, le=20,
        description="Plane inlier band: the larger of plane_inlier_distance_mm and this many expected noise sigmas.")
    depth_noise_correlation_px: float = Field(
        16.0, ge=1, le=100,
        description="Spatial correlation length of the depth noise, pixels (stereo matching windows); the plane "
                    "fit's uncertainty treats blocks of this size as clusters of correlated noise (cluster-robust "
                    "covariance), so that neighbouring pixels are not counted as independent evidence.")
    edge_min_score: float = Field(
        0.8, gt=0, le=1, description="Share of pixels either side of a row's depth edge that must be off / on the "
                                     "face plane for the row to count (0..1).")
    edge_colour_search_px: int = Field(
        3, ge=0, le=20, description="The colour edge is looked for this far either side of the depth edge, pixels.")
    edge_min_colour_step: float = Field(
        12.0, ge=0, le=765,
        description="Smallest colour step (sum of |R|,|G|,|B| differences of neighbouring pixels) accepted as the "
                    "colour edge; below it the depth edge is used.")
    edge_sigma_floor_px: float = Field(
        0.35, ge=0, le=5, description="Uncertainty an edge keeps however many rows agree (systematic edge bias), pixels.")
    edge_max_rows: int = Field(24, ge=3, le=1000, description="At most this many image rows are searched per edge.")
    edge_side_view_px: float = Field(
        4.0, ge=0, le=20,
        description="Where the camera sees the carrier's side beyond a face edge (it is outward of that side), the "
                    "edge found can lie up to this many pixels outside the face's corner: the side continues the "
                    "face's colour, and the stereo edge fattening (up to 3 px) carries the face's depth onto it. "
                    "Half of the smaller of this and the side's visible width is added to that edge's uncertainty. "
                    "0: not accounted for.")
    uncertainty_scale: float = Field(
        1.5, ge=1, le=10,
        description="The reported one-sigma uncertainties are the propagated ones times this factor, for error "
                    "sources the propagation does not see (disparity quantisation, edge blur). 1.5 makes 95 % of "
                    "errors fall within 2 sigma on the synthetic D455 data (eval prints this check).")
    landmark_sigma_px: float = Field(
        2.0, gt=0, le=100, description="Assumed landmark noise for the PnP cross-check's uncertainty, pixels.")
    pnp_unsure_sigma_px: float = Field(
        20.0, gt=0, le=1000, description="Assumed noise of a corner the detector is unsure of (confidence below "
                                         "validity.sure_corner_confidence) in the PnP cross-check, pixels: such "
                                         "corners are 6-18 px off (median) on a tuning split, against 0.5-1.2 px "
                                         "for the others, so they weigh little and widen the check's limits.")
    pattern_check: bool = Field(
        True, description="Sample the depth at the catalogue's reference regions, a band above the top edge and "
                          "the fork pockets, placed by the pose, for validity's face_pattern, face_top and "
                          "face_pockets checks (a carrier of another type whose hidden side the one-edge pose "
                          "cannot see).")
    place_unsure_below: float = Field(
        0.6, ge=0, le=1, description="Corners with a detector confidence below this (hidden, occluded) are placed "
                                     "from the pose and the catalogue's face rectangle in the reported landmarks "
                                     "(diagnostic image, eval-landmarks); 0: never. Validity still judges the "
                                     "detector's own corners. At most two are placed (of three or four below it, "
                                     "the two least confident); the other two check the pose. 0.6 was best of "
                                     "0.5-0.7 on a tuning split (seed 9101).")
    place_max_residual_px: float = Field(
        4.0, gt=0, le=100, description="Placing unsure corners needs the pose to project onto the other two "
                                       "corners within this many pixels (and to lie near the envelope, "
                                       "place_envelope_factor); otherwise the detector's corners stay.")
    place_envelope_factor: float = Field(
        1.5, ge=1, le=10, description="The pose that places unsure corners must lie inside the placement "
                                      "envelope around the expected pose widened by this factor: a carrier at "
                                      "the envelope's edge whose estimate strays a little beyond it is placed "
                                      "too, while a pose far off (a plane fitted onto the occluder) places nothing.")

    @model_validator(mode="after")
    def _depth_range(self) -> PoseSettings:
        if self.min_valid_depth_mm >= self.max_valid_depth_mm:
            raise ValueError("min_valid_depth_mm must be below max_valid_depth_mm")
        return self


class ValiditySettings(_Settings):
    """Checks a pose must pass to be reported VALID; failing one gives LOW_CONFIDENCE or NO_CARRIER."""

    min_landmark_confidence: float = Field(
        0.0, ge=0, le=1,
        description="Every one of the four landmarks needs at least this confidence (0..1); 0: no such floor. The "
                    "pose rests on the depth plane and the side edges, min_sure_corners asks for two corners the "
                    "detector did see, and the 3D size, PnP and edge checks refuse wrong corners: a hidden corner "
                    "alone is no evidence against the pose (0.2 before: 101 more correct valid poses, none wrong, "
                    "on seven splits; docs/commissioning.md, section 9).")
    min_sure_corners: int = Field(
        2, ge=0, le=4,
        description="At least this many landmarks need a confidence of sure_corner_confidence: two corners bound "
                    "the side or edge the pose can rest on. A mesh box's base half behind a column answered a KLT "
                    "request valid with one sure corner (seed-9304 frame 13/34); of 1160 correct valid poses on two "
                    "tuning splits none had fewer than two.")
    sure_corner_confidence: float = Field(
        0.5, ge=0, le=1, description="The confidence from which a landmark counts as sure for min_sure_corners (0..1).")
    face_width_tolerance_mm: float = Field(
        20.0, ge=0, description="The measured face width may differ from the catalogue's by this much, mm "
                                "(the larger of this and face_width_tolerance_pct applies).")
    face_width_tolerance_pct: float = Field(
        2.0, ge=0, le=100, description="The same, in % of the catalogue face width (tight enough to tell an 800 mm "
                                       "Euro pallet from an 835 mm mesh box).")
    face_height_tolerance_mm: float = Field(
        30.0, ge=0, description="The measured face height may differ from the catalogue's by this much, mm "
                                "(the larger of this and face_height_tolerance_pct applies).")
    face_height_tolerance_pct: float = Field(
        10.0, ge=0, le=100, description="The same, in % of the catalogue face height.")
    max_plane_residual_mm: float = Field(
        15.0, gt=0, description="RMS distance of the plane-fit inliers from the fitted face plane, at most, mm "
                                "(the larger of this and max_plane_residual_sigmas expected noise sigmas applies).")
    max_plane_residual_sigmas: float = Field(
        2.5, gt=0, le=20, description="The same, in expected depth-noise sigmas at the carrier's distance "
                                      "(pose.depth_noise_at_1m_mm, growing with distance squared).")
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
    no_carrier_confidence: float = Field(
        0.2, ge=0, le=1, description="Below this mean landmark confidence the detector saw no carrier: NO_CARRIER.")
    min_quad_area_px: float = Field(
        40.0, ge=0, description="The landmark quadrilateral must be convex, in TL, TR, BR, BL order and at least "
                                "this large, pixels^2.")
    require_both_edges: bool = Field(
        False, description="Both side edges of the face must be found on depth/colour. Off (default): when one edge "
                           "cannot be seen (outside the image, or behind something nearer) the other edge plus the "
                           "catalogue width gives the offset; an edge in view that is not found always fails, and "
                           "where the hidden edge is still found in a few rows, the width they give must match the "
                           "catalogue.")
    max_width_offset_share: float = Field(
        0.7, gt=0, le=10, description="With both side edges found, half the difference between their distance "
                                      "and the catalogue width (how far the centre is off if one edge is wrong) "
                                      "may be at most this share of the offset tolerance (a KLT at 0.84 m with "
                                      "one edge 19 mm inside was valid 9 mm off in a seed-9005 frame).")
    max_region_behind_share: float = Field(
        0.45, gt=0, le=1, description="Largest share of a reference region's sample points (placed by the pose) "
                                      "whose depth lies behind the face: a hole where the catalogue has a solid "
                                      "part means another carrier type or a wrong pose (0..1; needs "
                                      "pose.pattern_check). On five tuning splits two wrong types scored 0.6 and "
                                      "0.8; of 4140 correct valid poses 5 scored above 0.45 (at most 0.71).")
    one_edge_max_above_top: float = Field(
        0.8, gt=0, le=1, description="With one side edge hidden (the width unmeasured), the largest share of a band "
                                     "15-40 mm above the face's top edge whose depth lies on the face plane: the "
                                     "face continuing upward is a taller carrier's front (a mesh box's base, 190 mm, "
                                     "under a 144 mm pallet request) as often as a flush load. Tuning splits: wrong "
                                     "types 1.0, correct one-edge poses above 0.8 in 6 of 172 (0..1).")
    max_pocket_solid_share: float = Field(
        0.25, gt=0, le=1, description="Largest share of a fork pocket's sample points (placed by the pose, kept 4 px "
                                      "inside it, where the carrier and the floor leave the ray open well behind the "
                                      "face) whose depth lies on the face plane: solid material in a pocket is "
                                      "another carrier type (a Euro pallet's middle block in the pocket of an "
                                      "industrial pallet placed by one edge) or a blocked pocket (0..1; needs "
                                      "pose.pattern_check). Correct valid poses of a tuning split: 0 in 920 pockets.")
    min_region_points: int = Field(
        5, ge=1, le=15, description="A reference region or fork pocket is judged only when at least this many of its 15 "
                                    "sample points have depth and are not hidden by something nearer.")
    max_occluded_share: float = Field(
        0.5, ge=0, le=1, description="Largest share of the solid face hidden by something nearer (0..1).")
    min_edge_row_share: float = Field(
        0.4, ge=0, le=1,
        description="Share of the searched rows in which a side edge must be found, consistently with the other "
                    "rows (0..1). Where a turned face's side wall is in view beside the edge, the colour step "
                    "against the wall is weak and only 40-50 % of the rows give a consistent colour edge, yet "
                    "at the catalogue width: 0.4 instead of 0.5 gave 0.1-0.8 points more availability on six splits "
                    "and no valid result out of tolerance.")
    disagreement_sigmas: float = Field(
        3.0, gt=0, le=50, description="Independent estimates may also differ by this many combined sigmas "
                                      "(the larger of this and max_disagreement_* applies).")
    slope_dof_factor: float = Field(
        2.0, ge=0, le=100,
        description="The yaw's uncertainty check uses Student-t tails with this many times the effective "
                    "(Satterthwaite) degrees of freedom of the plane slope's cluster-robust variance, minus one, "
                    "where that is fewer than the clusters give: far and half-hidden faces rest their yaw on the "
                    "few noise clusters at their ends. 2 matches the measured 95 % quantiles of |yaw error| / "
                    "uncertainty; 0: the clusters only.")
    uncertainty_sigmas: float = Field(
        3.0, ge=0, le=20,
        description="VALID needs this many one-sigma uncertainties of each pose element to fit inside its tolerance "
                    "(1 % of depth, 1 degree, or the carrier type's override); far, small faces fail this first.")
    neighbour_max_gap_mm: float = Field(
        400.0, ge=0, le=5000, description="A second face on the same plane beginning within this gap beside the "
                                          "found carrier counts as a neighbour, mm.")
    neighbour_depth_window_mm: float = Field(
        250.0, gt=0, le=2000, description="A neighbour's face pixels lie within this distance of the found face "
                                          "plane (allows for its own yaw), mm.")
