"""Validity: a pose is VALID only when every check passes.

A wrong pose flagged valid drives forks into a pallet; a refused one costs a retry. So
each piece of evidence the estimator gathered must independently agree:

- the detector saw a carrier, confidently, as a sane quadrilateral;
- the depth shows a face plane there (coverage, inliers, residual), with both side edges;
- the face measures the catalogue's width and height in 3D and stands on the floor;
- the independent estimates agree (plane + edges vs. landmark PnP vs. reference regions);
- the uncertainty of every pose element fits inside its tolerance several times over;
- no second carrier beside it is as plausible an answer to the request;
- the pose lies inside the placement envelope around the expected pose (else OUT_OF_RANGE).

When the depth shows no face at the landmarks at all the answer is NO_CARRIER;
any other failed check gives LOW_CONFIDENCE. ``detail`` names every failed check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from appliance.domain import Landmarks, Pose, ResultCode
from appliance.pose.estimator import PoseEstimate, edge_confirmed, edge_hidden, quad_area
from appliance.pose.settings import ValiditySettings


class EnvelopeLike(Protocol):
    """How far the found pose may lie from the expected one (``appliance.config.EnvelopeSettings``)."""

    depth_mm: float
    offset_mm: float
    yaw_deg: float


@dataclass(frozen=True, slots=True)
class Envelope:
    """Default placement envelope (the use case: +-20 cm, +-10 degrees)."""

    depth_mm: float = 200.0
    offset_mm: float = 200.0
    yaw_deg: float = 10.0


@dataclass(frozen=True, slots=True)
class Verdict:
    code: ResultCode
    confidence: float
    detail: str
    failed: tuple[str, ...] = ()


def tolerance_of(est: PoseEstimate, depth_mm: float) -> tuple[float, float, float]:
    dp, op, yd = est.face.tolerance
    return abs(depth_mm) * dp / 100.0, abs(depth_mm) * op / 100.0, yd


def within_envelope(found: Pose, expected: Pose, envelope: EnvelopeLike) -> bool:
    d = found.minus(expected)
    return abs(d.depth_mm) <= envelope.depth_mm and abs(d.offset_mm) <= envelope.offset_mm \
        and abs(d.yaw_deg) <= envelope.yaw_deg


def _confidence(sigma: Pose, tol: tuple[float, float, float], landmark_conf: float) -> float:
    """Probability that every element is within tolerance under the Gaussian uncertainty, times the detector's."""
    p = 1.0
    for sd, t in zip((sigma.depth_mm, sigma.offset_mm, sigma.yaw_deg), tol):
        p *= math.erf(t / (max(sd, 1e-9) * math.sqrt(2.0))) if math.isfinite(sd) else 0.0
    return float(max(0.0, min(1.0, p * landmark_conf)))


def _quad_problem(pts: np.ndarray, min_area: float) -> str | None:
    q = np.asarray(pts, dtype=float).tolist()
    tl, tr, br, bl = q
    if not (tl[0] < tr[0] and bl[0] < br[0] and tl[1] < bl[1] and tr[1] < br[1]):
        return "landmarks are not in TL, TR, BR, BL order"
    # Convex with consistent (clockwise in image coordinates) turning at every corner.
    cross = []
    for i in range(4):
        a, b, c = q[i], q[(i + 1) % 4], q[(i + 2) % 4]
        cross.append((b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]))
    if not all(x > 0 for x in cross):
        return "landmark quadrilateral is not convex"
    area = quad_area(pts)
    if area < min_area:
        return f"landmark quadrilateral is only {area:.0f} px^2"
    return None


def student_t_multiplier(z: float, dof: float) -> float:
    """The Student-t quantile (``dof`` degrees of freedom) with the tail probability of the normal
    quantile ``z``: how many estimated sigmas give the confidence that ``z`` true sigmas would.
    Cornish-Fisher expansion: within 3 % of the exact quantile from 10 degrees of freedom on
    (z = 3: 3.96 for 10, exact 4.09), lower by up to 12 % below that, still far above z."""
    nu = max(float(dof), 1.0)
    z2 = z * z
    g1 = (z2 + 1.0) * z / 4.0
    g2 = ((5.0 * z2 + 16.0) * z2 + 3.0) * z / 96.0
    g3 = (((3.0 * z2 + 19.0) * z2 + 17.0) * z2 - 15.0) * z / 384.0
    g4 = ((((79.0 * z2 + 776.0) * z2 + 1482.0) * z2 - 1920.0) * z2 - 945.0) * z / 92160.0
    return z + g1 / nu + g2 / nu ** 2 + g3 / nu ** 3 + g4 / nu ** 4


def judge(est: PoseEstimate, landmarks: Landmarks, expected: Pose, v: ValiditySettings,
          envelope: EnvelopeLike) -> Verdict:
    conf = np.asarray(landmarks.confidence, dtype=float).ravel().tolist()  # four values: plain floats
    mean_conf = sum(conf) / len(conf) if conf else 0.0
    if not all(math.isfinite(c) for c in conf) or mean_conf < v.no_carrier_confidence:
        return Verdict(ResultCode.NO_CARRIER, 0.0, f"detector saw no carrier (landmark confidence {mean_conf:.2f})",
                       ("landmark_confidence",))
    if est.pose is None:
        no_face = est.failure.startswith(("no face plane", "too few depth", "landmarks lie outside"))
        code = ResultCode.NO_CARRIER if no_face else ResultCode.LOW_CONFIDENCE
        return Verdict(code, 0.0, est.failure or "no pose", ("pose",))

    fm = est.face
    pose, sigma = est.pose, est.sigma
    failed: list[tuple[str, str]] = []

    def fail(name: str, why: str) -> None:
        failed.append((name, why))

    if min(conf) < v.min_landmark_confidence:
        fail("landmark_confidence", f"landmark confidence {min(conf):.2f} < {v.min_landmark_confidence:g}")
    sure = sum(c >= v.sure_corner_confidence for c in conf)
    if sure < v.min_sure_corners:
        fail("sure_corners", f"{sure} landmark(s) with confidence >= {v.sure_corner_confidence:g}, "
                             f"fewer than {v.min_sure_corners}: the detector has not seen the face's shape")
    q = _quad_problem(np.asarray(landmarks.points, dtype=float), v.min_quad_area_px)
    if q:
        fail("landmark_geometry", q)

    # Depth evidence of a face plane.
    plane = est.plane
    if est.depth_coverage < v.min_depth_coverage:
        fail("depth_coverage", f"depth on {est.depth_coverage:.0%} of the face < {v.min_depth_coverage:.0%}")
    if est.visible_inlier_share < v.min_inlier_share:
        fail("plane_inliers", f"plane inliers {est.visible_inlier_share:.0%} of the visible face < "
                              f"{v.min_inlier_share:.0%}")
    if est.occluded_share > v.max_occluded_share:
        fail("occlusion", f"{est.occluded_share:.0%} of the face hidden by something nearer > "
                          f"{v.max_occluded_share:.0%}")
    max_rms = max(v.max_plane_residual_mm, v.max_plane_residual_sigmas * est.plane_noise_mm)
    if plane.rms_mm > max_rms:
        fail("plane_residual", f"plane residual {plane.rms_mm:.1f} mm > {max_rms:.1f} mm")
    edges = [e for e in (est.left, est.right) if edge_confirmed(e, v)]
    hidden = [e for e in (est.left, est.right) if not edge_confirmed(e, v) and edge_hidden(e)]
    if not edges:
        fail("edges", "no side edge found")
    elif len(edges) < 2 and (v.require_both_edges or not hidden):
        fail("edges", "only one side edge found" + ("" if hidden else ", the other one is in view"))

    # 3D size against the catalogue.
    w_tol = max(v.face_width_tolerance_mm, fm.width_mm * v.face_width_tolerance_pct / 100.0)
    h_tol = max(v.face_height_tolerance_mm, fm.height_mm * v.face_height_tolerance_pct / 100.0)
    if len(edges) == 2 and not (abs(est.width_mm - fm.width_mm) <= w_tol):
        fail("face_width", f"face width {est.width_mm:.0f} mm, catalogue {fm.width_mm:.0f} ± {w_tol:.0f} mm")
    elif len(edges) == 1:
        # The other edge, though not confirmed, may still have been found in a few rows: where it
        # contradicts the catalogue width that is evidence of another carrier type (a mesh box's
        # 835 mm base under a Euro pallet request), which the one-edge pose cannot see by itself.
        other = est.right if edges[0] is est.left else est.left
        partial = other if other is not None and other.rows >= 3 else None
        if partial is not None:
            width = est.left.s_mm - est.right.s_mm
            if not (abs(width - fm.width_mm) <= w_tol):
                side = "left" if partial is est.left else "right"
                fail("face_width", f"face width {width:.0f} mm to the {side} edge seen in {partial.rows} of "
                                   f"{partial.rows_searched} rows, catalogue {fm.width_mm:.0f} ± {w_tol:.0f} mm")
    if not (abs(est.height_mm - fm.height_mm) <= h_tol):
        fail("face_height", f"face height {est.height_mm:.0f} mm, catalogue {fm.height_mm:.0f} ± {h_tol:.0f} mm")
    if not (abs(est.bottom_z_mm) <= h_tol):
        fail("on_floor", f"face bottom {est.bottom_z_mm:.0f} mm above the floor (± {h_tol:.0f} mm)")

    # One edge hidden: nothing measured the width, so the face must at least end where its top is.
    top = est.above_top
    if len(edges) == 1 and top is not None and top.seen >= v.min_region_points \
            and top.on_face_share > v.one_edge_max_above_top:
        fail("face_top", f"the face continues above its top edge ({top.seen - top.behind} of {top.seen} points on "
                         f"the plane > {v.one_edge_max_above_top:.0%}) and one side edge is hidden: a taller "
                         f"carrier of another type?")

    # The catalogue's solid parts where the pose puts them.
    for r in est.pattern:
        if r.seen >= v.min_region_points and r.behind_share > v.max_region_behind_share:
            fail("face_pattern", f"reference region {r.name}: depth behind the face at {r.behind} of {r.seen} "
                                 f"points (> {v.max_region_behind_share:.0%}); another carrier type?")
            break

    for r in est.pockets:
        if r.seen >= v.min_region_points and r.on_face_share > v.max_pocket_solid_share:
            fail("face_pockets", f"fork pocket {r.name}: depth on the face plane at {r.seen - r.behind} of {r.seen} "
                                 f"points (> {v.max_pocket_solid_share:.0%}); another carrier type, or the pocket "
                                 f"is blocked?")
            break

    # Independent estimates must agree.
    k = v.disagreement_sigmas
    if est.pnp is not None:
        d = est.pnp.pose.minus(pose)
        ps = est.pnp.sigma
        lim_x = max(v.max_disagreement_mm, k * math.hypot(ps.depth_mm, sigma.depth_mm))
        lim_y = max(v.max_disagreement_mm, k * math.hypot(ps.offset_mm, sigma.offset_mm))
        lim_a = max(v.max_disagreement_deg, k * math.hypot(ps.yaw_deg, sigma.yaw_deg))
        if abs(d.depth_mm) > lim_x or abs(d.offset_mm) > lim_y or abs(d.yaw_deg) > lim_a:
            fail("pnp_agreement", f"landmark PnP differs by {d.depth_mm:+.0f} mm, {d.offset_mm:+.0f} mm, "
                                  f"{d.yaw_deg:+.1f} deg (limits {lim_x:.0f}, {lim_y:.0f}, {lim_a:.1f})")
    elif est.pnp_failed:  # no independent confirmation is not a passed check
        fail("pnp_agreement", "landmark PnP found no pose from these corners")
    if est.regions is not None:
        d = est.regions.minus(pose)
        if abs(d.depth_mm) > max(v.max_disagreement_mm, k * 3 * sigma.depth_mm) \
                or abs(d.yaw_deg) > max(v.max_disagreement_deg, k * 3 * sigma.yaw_deg):
            fail("regions_agreement", f"reference regions differ by {d.depth_mm:+.0f} mm, {d.yaw_deg:+.1f} deg")

    # Honest uncertainty: every element well inside its tolerance.
    tol = tolerance_of(est, pose.depth_mm)
    u = v.uncertainty_sigmas
    # Depth and yaw come from the plane fit, whose covariance rests on a few noise clusters when the
    # face is small or far: its standardised error then has Student-t tails, not normal ones.
    u_plane = student_t_multiplier(u, plane.n_clusters - 2) if plane is not None and plane.n_clusters else u
    # The yaw (the slope) rests mostly on the clusters at the face's ends: fewer degrees of freedom still.
    u_yaw = u_plane
    if v.slope_dof_factor > 0 and plane is not None and plane.slope_dof > 0:
        u_yaw = max(u_plane, student_t_multiplier(u, v.slope_dof_factor * plane.slope_dof - 1))
    for name, sd, t, unit, k in (("depth", sigma.depth_mm, tol[0], "mm", u_plane),
                                 ("offset", sigma.offset_mm, tol[1], "mm", u),
                                 ("yaw", sigma.yaw_deg, tol[2], "deg", u_yaw)):
        if not (k * sd <= t):
            fail(f"{name}_uncertainty", f"{name} uncertainty {sd:.2f} {unit} x {k:.2f} > tolerance {t:.2f} {unit}"
                 + (_sides_in_view(est) if name == "offset" else ""))
    if len(edges) == 2:
        # Two edges whose distance differs from the catalogue width: one of them is off, and the
        # centre with it by half the difference, whatever the edges' own row scatter says.
        half = abs(est.width_mm - fm.width_mm) / 2.0
        limit = v.max_width_offset_share * tol[1]
        if not (half <= limit):
            fail("edge_agreement", f"the edges are {est.width_mm:.1f} mm apart, catalogue {fm.width_mm:.0f} mm: the "
                                   f"centre may be {half:.1f} mm off > {limit:.1f} mm")

    # A second carrier beside it that answers the request as well.
    ours = math.hypot(pose.depth_mm - expected.depth_mm, pose.offset_mm - expected.offset_mm)
    for nb in est.neighbours:
        theirs = math.hypot(float(nb.centre_xy[0]) - expected.depth_mm, float(nb.centre_xy[1]) - expected.offset_mm)
        if theirs < ours + v.min_separation_mm:
            side = "left" if nb.side > 0 else "right"
            fail("second_carrier", f"a carrier {nb.gap_mm:.0f} mm to the {side} is {theirs:.0f} mm from the expected "
                                   f"position, the one found {ours:.0f} mm")

    confidence = _confidence(sigma, tol, mean_conf)
    names = {n for n, _ in failed}
    no_face = (est.visible_inlier_share < 0.5 * v.min_inlier_share or not edges
               or ("pnp_agreement" in names and "face_width" in names))
    if failed:
        code = ResultCode.NO_CARRIER if no_face else ResultCode.LOW_CONFIDENCE
        return Verdict(code, confidence, "; ".join(why for _, why in failed), tuple(n for n, _ in failed))
    if not within_envelope(pose, expected, envelope):
        d = pose.minus(expected)
        return Verdict(ResultCode.OUT_OF_RANGE, confidence,
                       f"carrier found {d.depth_mm:+.0f} mm, {d.offset_mm:+.0f} mm, {d.yaw_deg:+.1f} deg from the "
                       f"expected pose (envelope ±{envelope.depth_mm:g} mm, ±{envelope.offset_mm:g} mm, "
                       f"±{envelope.yaw_deg:g} deg)", ("envelope",))
    return Verdict(ResultCode.OK, confidence, "")


def _sides_in_view(est: PoseEstimate) -> str:
    """Why an edge is less sure than its rows' scatter: the carrier's side in view beyond it."""
    seen = [f"{name} side {e.side_view_mm:.0f} mm" for name, e in (("left", est.left), ("right", est.right))
            if e is not None and e.side_view_mm > 0]
    return f" (in view beyond the edge: {', '.join(seen)})" if seen else ""
