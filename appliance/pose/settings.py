"""What a site tunes in the pose estimator and the validity checks (config sections `pose`, `validity`).

Only what a site really changes is here: the camera's noise and range, the envelope of the plane
search, the confidence floors and the tolerances of the checks. Every other number is a named
constant beside the code that uses it (``REMOVED`` names where). How the defaults were found is in
docs/notes/pose-tuning-history.md.

Kept apart from the estimator so that configuration can be validated (and documented) without
importing numpy-heavy code. Every threshold that decides whether a pose is reported VALID lives in
``ValiditySettings``: a wrong valid pose drives forks into a pallet, so the defaults err towards refusing.
"""

from __future__ import annotations

from typing import Any, ClassVar, get_args

from pydantic import BaseModel, ConfigDict, Field, ValidatorFunctionWrapHandler, model_validator
from pydantic_core import ErrorType, PydanticCustomError, ValidationError


def _constant(name: str, module: str) -> str:
    return f"no longer a setting, it is the built-in constant {name} (appliance/pose/{module}.py): remove it"


# Keys that were settings and are not any more, and what each one's message says became of it.
REMOVED: dict[str, dict[str, str]] = {
    "pose": {
        "plane_inlier_distance_mm": _constant("PLANE_INLIER_MM", "estimator"),
        "plane_inlier_sigmas": _constant("PLANE_INLIER_SIGMAS", "estimator"),
        "plane_max_points": _constant("PLANE_MAX_POINTS", "estimator"),
        "max_grid_pixels": _constant("MAX_GRID_PIXELS", "estimator"),
        "face_mask_margin_px": _constant("FACE_MASK_MARGIN_PX", "estimator"),
        "random_seed": _constant("RANSAC_SEED", "estimator"),
        "edge_search_mm": _constant("EDGE_SEARCH_MM", "estimator"),
        "edge_min_score": _constant("EDGE_MIN_SCORE", "estimator"),
        "edge_colour_search_px": _constant("EDGE_COLOUR_SEARCH_PX", "estimator"),
        "edge_min_colour_step": _constant("EDGE_MIN_COLOUR_STEP", "estimator"),
        "edge_sigma_floor_px": _constant("EDGE_SIGMA_FLOOR_PX", "estimator"),
        "edge_max_rows": _constant("EDGE_MAX_ROWS", "estimator"),
        "edge_refinement": "no longer a setting, the side edges are always refined (they give the offset): remove it",
        "pattern_check": "no longer a setting, the pattern is always sampled (validity's face_pattern, face_top and "
                         "face_pockets checks need it): remove it",
    },
    "validity": {
        "sure_corner_confidence": "moved to pose.sure_corner_confidence (the estimator weighs the corners by it "
                                  "too): set it there",
        "min_edge_row_share": _constant("MIN_EDGE_ROW_SHARE", "evidence"),
        "max_plane_residual_sigmas": _constant("PLANE_RESIDUAL_SIGMAS", "checks"),
        "min_region_points": _constant("MIN_REGION_POINTS", "checks"),
        "slope_dof_factor": _constant("SLOPE_DOF_FACTOR", "checks"),
        "neighbour_max_gap_mm": _constant("NEIGHBOUR_MAX_GAP_MM", "neighbours"),
        "neighbour_depth_window_mm": _constant("NEIGHBOUR_DEPTH_WINDOW_MM", "neighbours"),
    },
}
_ERROR_TYPES = frozenset(get_args(ErrorType))


class _Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    section: ClassVar[str] = ""  # the config section, for the message on a removed key

    @model_validator(mode="wrap")
    @classmethod
    def _removed_keys(cls, data: Any, handler: ValidatorFunctionWrapHandler) -> Any:
        # A removed key would be refused as unknown: say what became of it, beside the other problems.
        removed = REMOVED.get(cls.section, {})
        if not isinstance(data, dict) or not removed.keys() & data.keys():
            return handler(data)
        problems: list[Any] = [{"type": PydanticCustomError("removed_setting", "{msg}", {"msg": removed[key]}),
                                "loc": (key,), "input": value} for key, value in data.items() if key in removed]
        try:
            handler({key: value for key, value in data.items() if key not in removed})
        except ValidationError as exc:
            for err in exc.errors(include_url=False):
                kind = err["type"] if err["type"] in _ERROR_TYPES else PydanticCustomError(
                    err["type"], "{msg}", {"msg": err["msg"]})
                problems.append({"type": kind, "loc": err["loc"], "input": err.get("input"), "ctx": err.get("ctx") or {}})
        raise ValidationError.from_exception_data(cls.__name__, problems)


class PoseSettings(_Settings):
    """How depth, offset and yaw are estimated from landmarks, depth and carrier geometry."""

    section: ClassVar[str] = "pose"

    min_valid_depth_mm: float = Field(
        200.0, ge=0, description="Depth pixels nearer than this are ignored (D455 minimum range), mm.")
    max_valid_depth_mm: float = Field(
        8000.0, gt=0, description="Depth pixels farther than this are ignored, mm.")
    depth_noise_at_1m_mm: float = Field(
        2.0, gt=0, le=100,
        description="Expected depth noise (one sigma) at 1 m; stereo noise grows with the square of the distance. "
                    "Sets the plane inlier band and the residual limit, not the reported uncertainty "
                    "(that comes from the measured residuals), mm.")
    depth_noise_correlation_px: float = Field(
        16.0, ge=1, le=100,
        description="Spatial correlation length of the depth noise, pixels (stereo matching windows); the plane "
                    "fit's uncertainty treats blocks of this size as clusters of correlated noise (cluster-robust "
                    "covariance), so that neighbouring pixels are not counted as independent evidence.")
    landmark_sigma_px: float = Field(
        2.0, gt=0, le=100, description="Assumed noise of a landmark the detector is sure of, pixels: the lateral "
                                       "uncertainty without side edges and the PnP cross-check's weights.")
    sure_corner_confidence: float = Field(
        0.5, ge=0, le=1, description="The detector confidence from which a corner counts as sure: it weighs "
                                     "landmark_sigma_px in the PnP cross-check (else pnp_unsure_sigma_px) and "
                                     "counts for validity.min_sure_corners (0..1).")
    pnp_unsure_sigma_px: float = Field(
        20.0, gt=0, le=1000, description="Assumed noise of a corner the detector is unsure of (confidence below "
                                         "sure_corner_confidence) in the PnP cross-check, pixels: such corners weigh "
                                         "little and widen the check's limits.")
    reference_region_shrink_mm: float = Field(
        10.0, ge=0, le=100,
        description="Each catalogue reference region is shrunk by this much on every side before its depth "
                    "pixels are used, so that landmark error and depth edge blur do not pull in background, mm.")
    plane_search_envelope_factor: float = Field(
        2.0, ge=1, le=20,
        description="The face plane is searched only where a carrier within this many placement envelopes of the "
                    "expected pose can stand (yaw and depth), so that the floor or an occluder far in front cannot "
                    "take the fit from a partly hidden face. A carrier beyond that is answered NO_CARRIER, within it "
                    "but outside the envelope OUT_OF_RANGE.")
    plane_ransac_iterations: int = Field(
        64, ge=1, le=10000, description="RANSAC iterations of the front-face plane fit (more: surer on cluttered "
                                        "scenes, slower).")
    pnp_cross_check: bool = Field(
        True, description="Also solve the pose from the landmarks alone (PnP) and compare it with the depth "
                          "estimate; their disagreement is checked by validity.max_disagreement_*, and corners "
                          "from which PnP finds no pose at all refuse.")
    edge_side_view_px: float = Field(
        4.0, ge=0, le=20,
        description="Where the camera sees the carrier's side beyond a face edge, the edge found can lie up to this "
                    "many pixels outside the face's corner (the side continues the face's colour, and stereo edge "
                    "fattening carries the face's depth onto it); half of the smaller of this and the side's visible "
                    "width is added to that edge's uncertainty. 0: not accounted for.")
    depth_scale_sigma: float = Field(
        0.01, ge=0, le=0.1,
        description="The camera's systematic depth scale error, relative, one sigma: a D455 whose depth reads "
                    "long by this share reads every distance from the camera long by it, so it is added in "
                    "quadrature to the depth and offset uncertainties (a pure scale leaves yaw unchanged). The "
                    "default 0.01 reads Intel's D455 datasheet figure for an uncalibrated unit (depth accuracy "
                    "within 2 % at 4 m) as two sigma; with it no pose meets the 1 % depth tolerance and every "
                    "result is refused (depth_uncertainty): calibrate the depth scale. After `carrier-appliance "
                    "calibrate`, set the depth scale uncertainty it prints (about 0.001-0.002).")
    disparity_offset_sigma_px: float = Field(
        0.04, ge=0, le=1,
        description="The camera's constant disparity error within one scene, one sigma, pixels: its relative depth "
                    "error grows with the distance (offset x depth / (focal length x 95 mm baseline)) and it turns "
                    "a turned face's slope, so it adds to depth, offset and yaw uncertainty. Calibrating the depth "
                    "scale at one distance does not remove it. 0.04 makes 2 sigma cover 93-94 % of depth errors "
                    "on synthetic data with offsets within +-0.08 px; with a calibrated scale it refuses some "
                    "results beyond 2.2 m.")
    uncertainty_scale: float = Field(
        1.5, ge=1, le=10,
        description="The reported one-sigma uncertainties are the propagated ones times this factor, for error "
                    "sources the propagation does not see (disparity quantisation, edge blur); eval prints how "
                    "many errors fall within 2 sigma.")
    place_unsure_below: float = Field(
        0.6, ge=0, le=1, description="Corners with a detector confidence below this (hidden, occluded) are placed "
                                     "from the pose and the catalogue's face rectangle in the reported landmarks "
                                     "(diagnostic image, eval-landmarks); 0: never. Validity still judges the "
                                     "detector's own corners. At most two are placed (of three or four below it, "
                                     "the two least confident); the other two check the pose.")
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

    section: ClassVar[str] = "validity"

    no_carrier_confidence: float = Field(
        0.2, ge=0, le=1, description="Below this mean landmark confidence the detector saw no carrier: NO_CARRIER.")
    min_landmark_confidence: float = Field(
        0.0, ge=0, le=1,
        description="Every one of the four landmarks needs at least this confidence (0..1); 0: no such floor. The "
                    "pose rests on the depth plane and the side edges, so a hidden corner alone is no evidence "
                    "against it.")
    min_sure_corners: int = Field(
        2, ge=0, le=4,
        description="At least this many landmarks need a confidence of pose.sure_corner_confidence: two corners "
                    "bound the side or edge the pose can rest on.")
    min_quad_area_px: float = Field(
        40.0, ge=0, description="The landmark quadrilateral must be convex, in TL, TR, BR, BL order and at least "
                                "this large, pixels^2.")
    face_width_tolerance_mm: float = Field(
        20.0, ge=0, description="The measured face width may differ from the catalogue's by this much, mm "
                                "(the larger of this and face_width_tolerance_pct applies).")
    face_width_tolerance_pct: float = Field(
        2.0, ge=0, le=100, description="The same, in % of the catalogue face width (2 % tells an 800 mm Euro "
                                       "pallet from an 835 mm mesh box).")
    face_height_tolerance_mm: float = Field(
        30.0, ge=0, description="The measured face height (and the face bottom's height above the floor) may "
                                "differ from the catalogue's by this much, mm (the larger of this and "
                                "face_height_tolerance_pct applies).")
    face_height_tolerance_pct: float = Field(
        10.0, ge=0, le=100, description="The same, in % of the catalogue face height.")
    max_plane_residual_mm: float = Field(
        15.0, gt=0, description="RMS distance of the plane-fit inliers from the fitted face plane, at most, mm "
                                "(or 2.5 expected noise sigmas at the carrier's distance, if larger).")
    min_inlier_share: float = Field(
        0.6, ge=0, le=1, description="Share of the visible face's depth points that are plane inliers, at least "
                                     "(0..1); below half of it the depth shows no face there (NO_CARRIER).")
    min_depth_coverage: float = Field(
        0.3, ge=0, le=1,
        description="Share of the solid face's pixels that have a depth value, at least (0..1); "
                    "below this (stereo dropouts: a dark or shiny face) the face counts from 5 % on only where "
                    "its depth and yaw uncertainty, widened for so sparse a face, still fit the tolerances.")
    max_occluded_share: float = Field(
        0.5, ge=0, le=1, description="Largest share of the solid face hidden by something nearer (0..1).")
    require_both_edges: bool = Field(
        False, description="Both side edges of the face must be found on depth/colour. Off (default): when one edge "
                           "cannot be seen (outside the image, or behind something nearer) the other edge plus the "
                           "catalogue width gives the offset; an edge in view that is not found always fails, and "
                           "where the hidden edge is still found in a few rows, the width they give must match the "
                           "catalogue.")
    max_width_offset_share: float = Field(
        0.7, gt=0, le=10, description="With both side edges found, half the difference between their distance "
                                      "and the catalogue width (how far the centre is off if one edge is wrong) "
                                      "may be at most this share of the offset tolerance.")
    max_region_behind_share: float = Field(
        0.45, gt=0, le=1, description="Largest share of a reference region's sample points (placed by the pose) "
                                      "whose depth lies behind the face: a hole where the catalogue has a solid "
                                      "part means another carrier type or a wrong pose (0..1).")
    one_edge_max_above_top: float = Field(
        0.8, gt=0, le=1, description="With one side edge hidden (the width unmeasured), the largest share of a band "
                                     "15-40 mm above the face's top edge whose depth lies on the face plane: the "
                                     "face continuing upward is a taller carrier's front as often as a flush load "
                                     "(0..1).")
    max_pocket_solid_share: float = Field(
        0.25, gt=0, le=1, description="Largest share of a fork pocket's sample points (placed by the pose, kept 4 px "
                                      "inside it) whose depth lies on the face plane: solid material in a pocket is "
                                      "another carrier type or a blocked pocket (0..1).")
    max_disagreement_mm: float = Field(
        30.0, gt=0, description="Largest allowed difference in depth or offset between independent "
                                "estimates (depth plane vs. PnP, reference regions), mm.")
    max_disagreement_deg: float = Field(
        3.0, gt=0, description="Largest allowed yaw difference between independent estimates, degrees.")
    disagreement_sigmas: float = Field(
        3.0, gt=0, le=50, description="Independent estimates may also differ by this many combined sigmas "
                                      "(the larger of this and max_disagreement_* applies).")
    uncertainty_sigmas: float = Field(
        3.0, ge=0, le=20,
        description="VALID needs this many one-sigma uncertainties of each pose element to fit inside its tolerance "
                    "(1 % of depth, 1 degree, or the carrier type's override); far, small faces fail this first.")
    min_separation_mm: float = Field(
        100.0, ge=0,
        description="Two carriers side by side whose face centres are closer than this to the expected position "
                    "difference cannot be told apart: the answer is LOW_CONFIDENCE rather than a guess, mm.")


def changed_settings(pose: PoseSettings, validity: ValiditySettings) -> list[str]:
    """``section.key: value (default D)`` for every setting that differs from its default, for the start-up log."""
    out = []
    for settings in (pose, validity):
        default = type(settings)()
        for name in type(settings).model_fields:
            value, was = getattr(settings, name), getattr(default, name)
            if value != was:
                out.append(f"{settings.section}.{name}: {value!r} (default {was!r})")
    return out


UNCALIBRATED_SHARE_OF_DEPTH = 0.01  # the depth tolerance: 1 % of the true depth (shared/spec/dataset-format.md)


def camera_depth_error_share(pose: PoseSettings, validity: ValiditySettings) -> float | None:
    """The share of every distance that the camera's depth scale alone takes of the allowed uncertainty, when
    it reaches the depth tolerance (no result can then be VALID); None for a calibrated camera."""
    share = validity.uncertainty_sigmas * pose.depth_scale_sigma
    return share if share >= UNCALIBRATED_SHARE_OF_DEPTH else None
