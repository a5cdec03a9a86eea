"""What the pose estimator found on one frame: one typed, frozen record (``Evidence``).

The estimator gathers it; ``appliance.pose.validity`` judges it. Each part carries its own
uncertainty: the plane fit its covariance and residual, each edge its sigma and the rows
behind it, PnP its reprojection covariance, the pattern samples how many points were seen.
A failure to estimate is a ``PoseFailure``, never a message to be parsed.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from appliance.domain import Pose
from appliance.pose.edges import EdgeFit
from appliance.pose.face import FaceModel
from appliance.pose.neighbours import Neighbour
from appliance.pose.pattern import RegionSupport
from appliance.pose.plane import LineFit
from appliance.pose.pnp import PnPResult

# An edge counts as found when it was found in at least this many rows...
MIN_EDGE_ROWS = 3
# ...and in this share of the rows searched (on a turned face the side wall weakens the colour step in
# over half the rows, yet the rest give the catalogue width; docs/notes/pose-tuning-history.md).
MIN_EDGE_ROW_SHARE = 0.4
# An edge is hidden (outside the image or behind something nearer) in at least this share of its rows.
HIDDEN_EDGE_ROW_SHARE = 0.5
# An edge with at least this share of its colour rows placed by a colour step across a no-depth band (``EdgeFit.
# band_rows``) counts only beside the other edge found: nothing in depth says the band was the face's, so
# the width between the two (``face_width``, ``edge_agreement``) must confirm it.
BAND_EDGE_MIN_SHARE = 0.25


class PoseFailure(enum.Enum):
    """Why the estimator found no pose; the value is the reason as reported."""

    LANDMARKS_NOT_FINITE = "landmarks are not finite"
    NO_HOMOGRAPHY = "landmarks are degenerate (no face homography)"
    QUAD_TOO_SMALL = "landmark quadrilateral is too small"
    OUTSIDE_IMAGE = "landmarks lie outside the image"
    NO_SOLID_FACE = "no solid face area inside the landmarks"
    TOO_FEW_DEPTH = "too few depth pixels on the face"
    NO_FACE_PLANE = "no face plane in the depth at the landmarks"
    NO_FACE_PLANE_NEAR = "no face plane in the depth at the landmarks near the expected pose"

    @property
    def no_face(self) -> bool:
        """The depth shows no face at the landmarks (nothing there: NO_CARRIER), not a face that cannot be measured."""
        return self in (PoseFailure.OUTSIDE_IMAGE, PoseFailure.TOO_FEW_DEPTH, PoseFailure.NO_FACE_PLANE,
                        PoseFailure.NO_FACE_PLANE_NEAR)


@dataclass(frozen=True, slots=True)
class CornerEvidence:
    """The detector's four corners as the estimator used them."""

    quad_area_px: float = 0.0   # signed area of TL, TR, BR, BL (positive in that order), pixels^2
    mm_per_px: float = math.nan  # face width over the quadrilateral's mean width in pixels
    sure: int = 0               # corners at or above ``sure_confidence``
    sure_confidence: float = math.nan  # pose.sure_corner_confidence, from which a corner counts as sure


@dataclass(frozen=True, slots=True)
class PlaneEvidence:
    """The front-face plane fitted to the depth; ``fit`` holds its covariance and inlier residual."""

    fit: LineFit
    noise_mm: float            # expected depth noise sigma at the face's distance
    depth_coverage: float      # share of the solid face pixels with a depth value
    n_points: int              # depth points that went into the fit
    occluded_share: float      # face points in front of the plane (something nearer hides them)
    visible_inlier_share: float  # plane inliers among the points not hidden by something nearer


@dataclass(frozen=True, slots=True)
class EdgeEvidence:
    """The face's side edges on depth and colour (each with its sigma and rows) and which of them count as found."""

    left: EdgeFit | None = None
    right: EdgeFit | None = None

    @property
    def left_found(self) -> bool:
        return edge_found_beside(self.left, self.right) and (
            not edge_across_band(self.left) or edge_found_beside(self.right, self.left))

    @property
    def right_found(self) -> bool:
        return edge_found_beside(self.right, self.left) and (
            not edge_across_band(self.right) or edge_found_beside(self.left, self.right))

    @property
    def found(self) -> tuple[EdgeFit, ...]:
        """The edges found, left first."""
        return tuple(e for e, ok in ((self.left, self.left_found), (self.right, self.right_found)) if ok)

    @property
    def hidden(self) -> tuple[EdgeFit | None, ...]:
        """The edges not found because they cannot be seen (outside the image, behind something nearer)."""
        return tuple(e for e, ok in ((self.left, self.left_found), (self.right, self.right_found))
                     if not ok and edge_hidden(e))


@dataclass(frozen=True, slots=True)
class FaceSize:
    """The face measured in 3D on the plane: width between the edges, height and bottom from the landmarks."""

    width_mm: float   # between the two edges found; between the landmarks when neither is; nan with one
    height_mm: float  # top minus bottom landmarks on the plane
    bottom_z_mm: float  # bottom landmarks' height above the floor


@dataclass(frozen=True, slots=True)
class RegionsEvidence:
    """The study's reference regions: a second yaw and depth (offset from the fused lateral position)."""

    pose: Pose | None
    used: int  # regions with depth points (at least two give a pose)


@dataclass(frozen=True, slots=True)
class PnPEvidence:
    """Perspective-n-point of the four corners on the floor: a pose without depth, with its covariance."""

    result: PnPResult | None  # None: the corners give no pose


@dataclass(frozen=True, slots=True)
class PatternEvidence:
    """Depth where the pose puts the catalogue's solid parts, the band above the top edge and the fork pockets."""

    regions: tuple[RegionSupport, ...] = ()
    above_top: RegionSupport | None = None  # None: not sampled (no taller type in the catalogue)
    pockets: tuple[RegionSupport, ...] = ()


@dataclass(frozen=True, slots=True)
class Evidence:
    """Everything the estimator found on one frame; ``pose`` is None when it found none (``failure`` says why)."""

    face: FaceModel
    corners: CornerEvidence = CornerEvidence()
    failure: PoseFailure | None = None
    pose: Pose | None = None
    sigma: Pose | None = None      # one sigma of the pose elements
    camera_sigma: Pose | None = None  # the camera's systematic part of ``sigma`` (depth scale, disparity offset)
    lateral_source: str = ""       # "edges", "left edge", "right edge", "landmarks"
    plane: PlaneEvidence | None = None
    edges: EdgeEvidence = EdgeEvidence()
    size: FaceSize | None = None
    regions: RegionsEvidence | None = None
    pnp: PnPEvidence | None = None  # None: not run (pose.pnp_cross_check off)
    pattern: PatternEvidence = PatternEvidence()
    neighbours: tuple[Neighbour, ...] = ()


def edge_confirmed(e: EdgeFit | None, min_row_share: float = MIN_EDGE_ROW_SHARE) -> bool:
    """An edge found in enough of the rows searched."""
    return e is not None and e.rows >= MIN_EDGE_ROWS and e.share >= min_row_share


def edge_found_beside(e: EdgeFit | None, other: EdgeFit | None) -> bool:
    """An edge confirmed on its own, or, beside an ``other`` edge confirmed on its own, in enough of the rows
    whose depth can show it (``EdgeFit.telling_share``): a dark or shiny face leaves whole rows without
    depth, which neither show the edge nor deny it. Only as the second edge: the width between the two must
    then match the catalogue (``face_width``, ``edge_agreement``), so a few rows never place the face alone."""
    if edge_confirmed(e):
        return True
    return edge_confirmed(other) and e is not None and e.rows >= MIN_EDGE_ROWS \
        and e.telling_share >= MIN_EDGE_ROW_SHARE


def edge_across_band(e: EdgeFit | None) -> bool:
    """An edge placed in part where the depth showed none (``BAND_EDGE_MIN_SHARE`` of its colour rows or more):
    it never stands alone."""
    return e is not None and e.band_rows > 0 and e.band_rows >= BAND_EDGE_MIN_SHARE * e.colour_rows


def edge_hidden(e: EdgeFit | None) -> bool:
    """An edge that cannot be seen: outside the image or behind something nearer in most rows."""
    return e is None or e.rows_searched == 0 or e.hidden_share >= HIDDEN_EDGE_ROW_SHARE
