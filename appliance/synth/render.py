"""Fast numpy ray caster for box worlds: floor, walls and axis-aligned boxes, exact per pixel.

Every plane is ray-cast analytically: for a plane n.X = c in the camera frame the hit
depth of the ray (x', y', 1) through a pixel is z = c / (n0 x' + n1 y' + n2), an outer
sum over image columns and rows, so a face costs a few array passes over its projected
bounding box. Hits are kept in a z-buffer with the face id and two face coordinates
(mm, in the object frame) from which the procedural textures (wood grain, dirt, floor
markings) are evaluated once per visible pixel. Mesh parts pass rays between the wires.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from appliance.geometry import CameraIntrinsics, RigidTransform, carrier_to_vehicle
from appliance.synth.scene import SceneObject, SceneSpec

NEAR_MM = 50.0
TEX_N = 256
SKY_RGB = np.array([0.05, 0.05, 0.055], np.float32)


@dataclass(slots=True)
class RenderOutput:
    color_linear: np.ndarray     # 3xHxW (planar) float32 radiance before the sensor
    depth_mm: np.ndarray         # HxW float32 true z depth, 0 where nothing is hit
    ir_albedo: np.ndarray        # HxW float32: how well the IR pattern is seen (dropouts)
    object_index: np.ndarray     # HxW int16: index into spec.objects, -1 floor/walls/sky
    visible_px: np.ndarray       # per object: pixels it wins in the z-buffer
    alone_px: np.ndarray         # per carrier object: pixels it would cover alone (0 for others)
    # visible_px of a carrier counts the pixels of its silhouette showing it or its own goods


# ----------------------------------------------------------------------------- textures

def _band_noise(rng: np.random.Generator, lo: float, hi: float, ax: float = 1.0, ay: float = 1.0) -> np.ndarray:
    """Tileable band-limited noise (TEX_N x TEX_N), unit standard deviation."""
    f = np.fft.fftfreq(TEX_N) * TEX_N
    fy, fx = np.meshgrid(f, f, indexing="ij")
    r = np.hypot(fx * ax, fy * ay)
    filt = np.exp(-(r / hi) ** 2) * (1 - np.exp(-(r / lo) ** 2))
    spec = (rng.standard_normal((TEX_N, TEX_N)) + 1j * rng.standard_normal((TEX_N, TEX_N))) * filt
    n = np.real(np.fft.ifft2(spec))
    return ((n - n.mean()) / (n.std() + 1e-9)).astype(np.float32).ravel()


@lru_cache(maxsize=1)
def textures() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(20240611)  # fixed: textures are part of the code, not of a frame
    return {
        "fine": _band_noise(rng, 20, 90),
        "grain": _band_noise(rng, 4, 60, ax=0.12, ay=1.0),  # rows: across the grain (fast), cols: along
        "blob": _band_noise(rng, 1.5, 7),
        "blob2": _band_noise(rng, 3, 14),
    }


def tex(t: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Nearest-texel lookup, coordinates in texels, wrapping."""
    ia = a.astype(np.int32) & (TEX_N - 1)
    ib = b.astype(np.int32) & (TEX_N - 1)
    return np.take(t, (ia << 8) | ib)


@lru_cache(maxsize=8)
def _vignette(w: int, h: int) -> np.ndarray:
    u = (np.arange(w, dtype=np.float32) - (w - 1) / 2) / (w / 2)
    v = (np.arange(h, dtype=np.float32) - (h - 1) / 2) / (w / 2)
    return (u[None, :] ** 2 + v[:, None] ** 2).astype(np.float32)


# ----------------------------------------------------------------------------- rasteriser

class _Raster:
    """Z-buffer with face ids and per-pixel face coordinates (across, along the grain)."""

    def __init__(self, intr: CameraIntrinsics) -> None:
        w, h = intr.width, intr.height
        self.intr = intr
        self.w, self.h = w, h
        self.xs = ((np.arange(w) - intr.cx) / intr.fx).astype(np.float32)
        self.ys = ((np.arange(h) - intr.cy) / intr.fy).astype(np.float32)
        self.z = np.full((h, w), np.inf, np.float32)
        self.fid = np.full((h, w), -1, np.int32)
        self.ga = np.zeros((h, w), np.float32)
        self.gb = np.zeros((h, w), np.float32)
        self.px_mm = np.float32(1.0 / intr.fx)

    def plane_depth(self, n: np.ndarray, c: float, v0: int = 0, v1: int | None = None, u0: int = 0,
                    u1: int | None = None) -> np.ndarray:
        """z of the hits of the plane n.X = c over a pixel rectangle (inf where missed or behind)."""
        xs, ys = self.xs[u0:u1], self.ys[v0:v1]
        denom = (np.float32(n[1]) * ys + np.float32(n[2]))[:, None] + np.float32(n[0]) * xs[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.float32(c) / denom
        z[~(z > NEAR_MM)] = np.inf
        return z

    def face(self, bb: tuple[int, int, int, int], n: list[float], c: float, e1: list[float], k1: float,
             e2: list[float], k2: float, s_lo: float, s_hi: float, t_lo: float, t_hi: float, fid: int, swap: bool,
             mesh: tuple[float, float] | None, cover: np.ndarray | None) -> None:
        """Cast one rectangle into the z-buffer over its pixel box ``bb``.

        The plane is n.X = c (camera frame); s = e1.X - k1 and t = e2.X - k2 are its face
        coordinates, inside for s_lo <= s <= s_hi and t_lo <= t <= t_hi.
        """
        v0, v1, u0, u1 = bb
        xs, ys = self.xs[u0:u1], self.ys[v0:v1]
        f32 = np.float32
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            z = (f32(n[1]) * ys + f32(n[2]))[:, None] + f32(n[0]) * xs[None, :]
            np.divide(f32(c), z, out=z)
            s = (f32(e1[1]) * ys + f32(e1[2]))[:, None] + f32(e1[0]) * xs[None, :]
            s *= z
            s -= f32(k1)
            t = (f32(e2[1]) * ys + f32(e2[2]))[:, None] + f32(e2[0]) * xs[None, :]
            t *= z
            t -= f32(k2)
            inside = z > NEAR_MM
            inside &= s >= f32(s_lo)
            inside &= s <= f32(s_hi)
            inside &= t >= f32(t_lo)
            inside &= t <= f32(t_hi)
            if mesh is not None:
                pitch = f32(mesh[0])
                wz = np.maximum(f32(mesh[1]), z * (self.px_mm * f32(1.1)))  # keep wires >= ~1 px
                inside &= (np.mod(s - f32(s_lo), pitch) < wz) | (np.mod(t - f32(t_lo), pitch) < wz)
            if cover is not None:
                cover[v0:v1, u0:u1] |= inside
            zb = self.z[v0:v1, u0:u1]
            inside &= z < zb
        if not inside.any():
            return
        np.copyto(zb, z, where=inside)
        np.copyto(self.fid[v0:v1, u0:u1], np.int32(fid), where=inside)
        a, b = (t, s) if not swap else (s, t)
        np.copyto(self.ga[v0:v1, u0:u1], a, where=inside)
        np.copyto(self.gb[v0:v1, u0:u1], b, where=inside)


# LUT columns per face
_R, _G, _B, _SHADE, _GRAIN, _FINE, _DIRT, _DR, _DG, _DB, _STEREO, _SPEC, _NCOL = range(13)
GLOSS_EXPONENT = 8.0  # broad sheen: one highlight value per face, so a sharp lobe would flicker


def _object_faces(raster: _Raster, obj: SceneObject, cam_from_world: RigidTransform, light: np.ndarray,
                  ambient: float, diffuse: float, lut: list[np.ndarray], obj_of_face: list[int], oi: int,
                  cover: np.ndarray | None) -> tuple[int, int, int, int] | None:
    """Cast the camera-facing faces of an object's boxes; returns the pixel box of all of them."""
    world_from_obj = carrier_to_vehicle(obj.placement)
    T = cam_from_world.compose(world_from_obj)
    cam = T.inverse().t.tolist()
    lo_a = np.array([b.min_mm for b in obj.boxes], float)
    hi_a = np.array([b.max_mm for b in obj.boxes], float)
    mins_all, maxs_all = lo_a.min(axis=0).tolist(), hi_a.max(axis=0).tolist()
    faces: list[tuple[int, int, float, float]] = []  # box, normal axis, plane coordinate, sign
    for k, (box, lo, hi) in enumerate(zip(obj.boxes, lo_a.tolist(), hi_a.tolist())):
        if box.mesh is not None:  # one see-through plane in the middle of the thin axis
            a = int(np.argmin(np.subtract(hi, lo)))
            mid = (lo[a] + hi[a]) / 2
            faces.append((k, a, mid, 1.0 if cam[a] > mid else -1.0))
            continue
        for a in range(3):
            if cam[a] < lo[a]:
                faces.append((k, a, lo[a], -1.0))
            elif cam[a] > hi[a]:
                faces.append((k, a, hi[a], 1.0))
    if not faces:
        return None
    F = len(faces)
    kk = np.array([f[0] for f in faces])
    aa = np.array([f[1] for f in faces])
    bb_ax = np.where(aa == 0, 1, 0)
    cc_ax = np.where(aa == 2, 1, 2)
    rows = np.arange(F)
    lo, hi = lo_a[kk], hi_a[kk]
    p0 = lo.copy()
    p0[rows, aa] = [f[2] for f in faces]
    l1 = (hi - lo)[rows, bb_ax]
    l2 = (hi - lo)[rows, cc_ax]
    eye = np.eye(3)
    e1, e2 = eye[bb_ax], eye[cc_ax]
    n = eye[aa] * np.array([f[3] for f in faces])[:, None]
    corners = np.stack([p0, p0 + l1[:, None] * e1, p0 + l2[:, None] * e2, p0 + l1[:, None] * e1 + l2[:, None] * e2],
                       axis=1) @ T.R.T + T.t
    zc = corners[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = raster.intr.project(np.where(zc[..., None] > NEAR_MM, corners, np.array([0.0, 0.0, 1.0])))
    u0 = np.clip(np.floor(uv[..., 0].min(axis=1)) - 1, 0, raster.w).astype(int)
    u1 = np.clip(np.ceil(uv[..., 0].max(axis=1)) + 2, 0, raster.w).astype(int)
    v0 = np.clip(np.floor(uv[..., 1].min(axis=1)) - 1, 0, raster.h).astype(int)
    v1 = np.clip(np.ceil(uv[..., 1].max(axis=1)) + 2, 0, raster.h).astype(int)
    partly_behind = (zc < NEAR_MM).any(axis=1)
    u0[partly_behind], v0[partly_behind] = 0, 0
    u1[partly_behind], v1[partly_behind] = raster.w, raster.h
    keep = ~(zc < NEAR_MM).all(axis=1) & (u0 < u1) & (v0 < v1)
    R, t = T.R, T.t
    p0c, e1c, e2c, nc = p0 @ R.T + t, e1 @ R.T, e2 @ R.T, n @ R.T
    cn = (nc * p0c).sum(axis=1)
    ox, oy = obj.tex_offset
    s_lo = p0[rows, bb_ax] + ox
    t_lo = p0[rows, cc_ax] + oy
    k1 = (e1c * p0c).sum(axis=1) - s_lo  # s = e1.X - k1 runs over [s_lo, s_lo + l1]
    k2 = (e2c * p0c).sum(axis=1) - t_lo
    # appearance per face: colour, shading (Lambert + ambient, darker inside the object), texture
    shade_dir = np.maximum(0.0, (n @ world_from_obj.R.T) @ light)
    plane = p0[rows, aa]
    bound = np.where(n[rows, aa] > 0, np.asarray(maxs_all)[aa], np.asarray(mins_all)[aa])
    mesh = np.array([obj.boxes[k].mesh is not None for k in kk])
    ao = np.where((np.abs(plane - bound) < 1.0) | mesh, 1.0, 0.55)
    grain_axis = np.argmax(hi - lo, axis=1)
    block = _face_appearance(obj, kk, aa, grain_axis)
    block[:, _SHADE] = ao * (ambient + diffuse * shade_dir)
    gloss = np.array([obj.appearances[obj.boxes[k].appearance].gloss for k in kk.tolist()])
    if gloss.any():
        centre = p0 + 0.5 * l1[:, None] * e1 + 0.5 * l2[:, None] * e2
        block[:, _SPEC] = _highlight(gloss, centre, np.asarray(cam), world_from_obj.R.T @ light, n, diffuse)
    base = sum(len(b) for b in lut)
    lut.append(block)
    obj_of_face.extend([oi] * F)
    swap = grain_axis == cc_ax  # grain runs along t: across = s
    if not keep.any():
        return None
    ncl, e1l, e2l = nc.tolist(), e1c.tolist(), e2c.tolist()
    for i in np.flatnonzero(keep).tolist():
        raster.face((int(v0[i]), int(v1[i]), int(u0[i]), int(u1[i])), ncl[i], float(cn[i]), e1l[i], float(k1[i]),
                    e2l[i], float(k2[i]), float(s_lo[i]), float(s_lo[i] + l1[i]), float(t_lo[i]),
                    float(t_lo[i] + l2[i]), base + i, bool(swap[i]), obj.boxes[kk[i]].mesh, cover)
    return int(v0[keep].min()), int(v1[keep].max()), int(u0[keep].min()), int(u1[keep].max())


def _face_appearance(obj: SceneObject, kk: np.ndarray, aa: np.ndarray, grain_axis: np.ndarray) -> np.ndarray:
    """Each face's colour, grain, fine texture, dirt and stereo texture (shading and highlight come later)."""
    block = np.zeros((len(kk), _NCOL), np.float32)
    for i, k in enumerate(kk.tolist()):
        box = obj.boxes[k]
        app = obj.appearances[box.appearance]
        block[i, _R:_B + 1] = np.multiply(app.rgb, box.tint)
        block[i, _GRAIN] = app.grain if grain_axis[i] != aa[i] else app.grain * 0.3
        block[i, _FINE], block[i, _DIRT], block[i, _STEREO] = app.fine, app.dirt, app.stereo
        block[i, _DR:_DB + 1] = app.dirt_rgb
    return block


def _highlight(gloss: np.ndarray, centre: np.ndarray, cam: np.ndarray, light: np.ndarray, n: np.ndarray,
               diffuse: float) -> np.ndarray:
    """Blinn-Phong highlight at each face centre, in the object frame (``cam``, ``light`` there too)."""
    view = cam[None, :] - centre
    view /= np.linalg.norm(view, axis=1, keepdims=True) + 1e-9
    half = view + light[None, :]
    half /= np.linalg.norm(half, axis=1, keepdims=True) + 1e-9
    return gloss * diffuse * np.maximum(0.0, (n * half).sum(axis=1)) ** GLOSS_EXPONENT


def _outer(e: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """e . (x', y', 1) for every pixel of the grid (rows ys, columns xs)."""
    return (np.float32(e[1]) * ys + np.float32(e[2]))[:, None] + np.float32(e[0]) * xs[None, :]


def _plane_z(n: np.ndarray, c: float, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.float32(c) / _outer(n, xs, ys)
    z[~(z > NEAR_MM)] = np.inf
    return z


def _background_depth(spec: SceneSpec, cam_from_world: RigidTransform, xs: np.ndarray,
                      ys: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[RigidTransform]]:
    """z of the first floor/wall hit and its class (0 floor, i+1 wall i, -1 nothing)."""
    world_from_cam = cam_from_world.inverse()
    n_floor = cam_from_world.R @ np.array([0.0, 0.0, 1.0])
    zbg = _plane_z(n_floor, float(n_floor @ cam_from_world.t), xs, ys)
    cls = np.zeros(zbg.shape, np.int8)
    wall_T = []
    for i, wall in enumerate(spec.walls):
        wT = cam_from_world.compose(carrier_to_vehicle(wall.placement))
        n = wT.R @ np.array([1.0, 0.0, 0.0])
        zw = _plane_z(n, float(n @ wT.t), xs, ys)
        with np.errstate(invalid="ignore"):
            height = zw * _outer(world_from_cam.R[2], xs, ys) + np.float32(world_from_cam.t[2])
            zw[height > wall.height_mm] = np.inf
        closer = zw < zbg
        cls[closer] = i + 1
        np.copyto(zbg, zw, where=closer)
        wall_T.append(wT)
    cls[~np.isfinite(zbg)] = -1
    return zbg, cls, wall_T


_LUMA = np.array([0.3, 0.5, 0.2], np.float32)


def _shade_background(spec: SceneSpec, cam_from_world: RigidTransform, intr: CameraIntrinsics, light: np.ndarray,
                      bboxes: list[tuple[int, int, int, int] | None]) -> tuple[np.ndarray, np.ndarray]:
    """Floor and wall colours at half resolution (they carry little fine detail), upsampled."""
    T = textures()
    L = spec.lighting
    w2, h2 = intr.width // 2, intr.height // 2
    xs = ((2 * np.arange(w2) + 0.5 - intr.cx) / intr.fx).astype(np.float32)
    ys = ((2 * np.arange(h2) + 0.5 - intr.cy) / intr.fy).astype(np.float32)
    zbg, cls, wall_T = _background_depth(spec, cam_from_world, xs, ys)
    zc = np.where(np.isfinite(zbg), zbg, np.float32(1e6))
    world_from_cam = cam_from_world.inverse()
    R, t = world_from_cam.R, world_from_cam.t
    col = np.empty((3, h2, w2), np.float32)
    col[:] = SKY_RGB[:, None, None]
    ir = np.zeros((h2, w2), np.float32)
    px_mm = np.float32(2.0 / intr.fx)

    # floor: concrete / coating texture, stains, joints, painted markings, contact shadows
    fl = spec.floor
    with np.errstate(invalid="ignore", over="ignore"):
        X = zc * _outer(R[0], xs, ys) + np.float32(t[0])
        Y = zc * _outer(R[1], xs, ys) + np.float32(t[1])
        m = 1.0 + fl.fine * tex(T["fine"], X * np.float32(1 / 4.0), Y * np.float32(1 / 4.0))
        m += fl.coarse * tex(T["blob2"], X * np.float32(1 / 12.0), Y * np.float32(1 / 12.0))
        stain = tex(T["blob"], X * np.float32(1 / 20.0) + 91, Y * np.float32(1 / 20.0) + 17)
        m *= 1.0 - 0.5 * np.clip(stain - np.float32(2.6 - 1.2 * fl.stains), 0, 0.6)
        if fl.joint_spacing_mm > 0:
            jw = np.maximum(np.float32(6.0), zc * px_mm * np.float32(0.6))
            sp = np.float32(fl.joint_spacing_mm)
            m[(np.mod(X, sp) < jw) | (np.mod(Y, sp) < jw)] *= 0.55
        alb = np.empty((3, h2, w2), np.float32)
        alb[:] = np.asarray(fl.rgb, np.float32)[:, None, None]
        if fl.markings:
            wear = tex(T["blob2"], X * np.float32(1 / 2.0) + 5, Y * np.float32(1 / 2.0) + 9)
            for mk in fl.markings:
                ins = (X >= mk.x0) & (X <= mk.x1) & (Y >= mk.y0) & (Y <= mk.y1) & (wear > (mk.wear * 3 - 2.0))
                for c in range(3):
                    alb[c][ins] = mk.rgb[c]
    shadow = np.ones((h2, w2), np.float32)
    for obj, bb in zip(spec.objects, bboxes):
        if bb is not None:
            _floor_shadow(obj, X, Y, shadow, bb)
    floor = cls == 0
    fac = np.maximum(m, 0.1) * shadow * np.float32(L.ambient + L.diffuse * max(0.0, float(light[2])))
    for c in range(3):
        col[c] = np.where(floor, alb[c] * fac, col[c])
    ir = np.where(floor, (_LUMA[0] * alb[0] + _LUMA[1] * alb[1] + _LUMA[2] * alb[2]) * np.maximum(m, 0.1), ir)

    for i, (wall, wT) in enumerate(zip(spec.walls, wall_T)):
        sel = cls == i + 1
        if not sel.any():
            continue
        Ri, ti = wT.inverse().R, wT.inverse().t  # camera -> wall frame: y along the wall, z up
        S = (zc * _outer(Ri[1], xs, ys) + np.float32(ti[1]))[sel]
        Z = (zc * _outer(Ri[2], xs, ys) + np.float32(ti[2]))[sel]
        dado = Z < wall.dado_height_mm
        m = 1.0 + 0.08 * tex(T["fine"], S * np.float32(1 / 6.0), Z * np.float32(1 / 6.0))
        m += 0.05 * tex(T["blob2"], S * np.float32(1 / 25.0), Z * np.float32(1 / 25.0))
        nw = carrier_to_vehicle(wall.placement).R @ np.array([-1.0, 0.0, 0.0])
        shade = np.float32(L.ambient + L.diffuse * max(0.0, float(nw @ light)) * 0.8)
        lum = np.zeros_like(m)
        for c in range(3):
            a = np.where(dado, np.float32(wall.dado_rgb[c]), np.float32(wall.rgb[c])) * m
            col[c][sel] = a * shade
            lum += _LUMA[c] * a
        ir[sel] = lum
    size = (intr.width, intr.height)
    up = np.stack([cv2.resize(col[c], size, interpolation=cv2.INTER_LINEAR) for c in range(3)])
    return up, cv2.resize(ir, size, interpolation=cv2.INTER_LINEAR)


def render(spec: SceneSpec) -> RenderOutput:
    intr = spec.intrinsics
    h, w = intr.height, intr.width
    T = textures()
    ras = _Raster(intr)
    cam_from_world = spec.camera_from_world()
    L = spec.lighting
    light = np.asarray(L.direction, float)
    light /= np.linalg.norm(light)

    zbg, _, _ = _background_depth(spec, cam_from_world, ras.xs, ras.ys)
    ras.z = zbg

    lut: list[np.ndarray] = []
    obj_of_face: list[int] = []
    covers: dict[int, np.ndarray] = {}
    bboxes: list[tuple[int, int, int, int] | None] = []
    for oi, obj in enumerate(spec.objects):
        cover = None
        if obj.kind == "carrier":
            cover = covers[oi] = np.zeros((h, w), bool)
        bboxes.append(_object_faces(ras, obj, cam_from_world, light, L.ambient, L.diffuse, lut, obj_of_face, oi,
                                    cover))

    lin, ir = _shade_background(spec, cam_from_world, intr, light, bboxes)
    linf, irf = lin.reshape(3, -1), ir.reshape(-1)
    # objects, deferred: textures once per visible pixel
    idx = np.flatnonzero(ras.fid.ravel() >= 0)
    n_obj = len(spec.objects)
    obj_index = np.full((h, w), -1, np.int16)
    visible = np.zeros(n_obj, np.int64)
    if idx.size:
        f = ras.fid.ravel()[idx]
        P = np.take(np.concatenate(lut).T, f, axis=1)  # (columns, pixels): contiguous rows
        ga, gb = ras.ga.ravel()[idx], ras.gb.ravel()[idx]
        m = 1.0 + P[_GRAIN] * tex(T["grain"], ga * np.float32(1 / 1.3), gb * np.float32(1 / 30.0))
        m += P[_FINE] * tex(T["fine"], ga * np.float32(1 / 2.5), gb * np.float32(1 / 2.5))
        np.maximum(m, 0.2, out=m)
        blob = tex(T["blob2"], ga * np.float32(1 / 3.0), gb * np.float32(1 / 3.0))
        dirtw = np.clip((blob - (2.0 - 2.5 * P[_DIRT])) * 0.8, 0, 0.6) * (P[_DIRT] > 0)
        lum = np.zeros_like(m)
        for c in range(3):
            a = P[_R + c] * m
            a += (P[_DR + c] - a) * dirtw
            linf[c, idx] = a * P[_SHADE] + P[_SPEC]
            lum += _LUMA[c] * a
        irf[idx] = lum * P[_STEREO]
        oof = np.asarray(obj_of_face, np.int16)[f]
        obj_index.reshape(-1)[idx] = oof
        visible = np.bincount(oof, minlength=n_obj)

    depth = np.where(np.isfinite(ras.z), ras.z, np.float32(0)).astype(np.float32)
    alone = np.zeros(n_obj, np.int64)
    for oi, cov in covers.items():
        alone[oi] = int(np.count_nonzero(cov))
        # the carrier's own goods hide its deck, not its face: they do not count against it
        goods = [j for j, o in enumerate(spec.objects) if o.attached_to == oi]
        if goods:
            own = obj_index == oi
            for j in goods:
                own |= obj_index == j
            visible[oi] = int(np.count_nonzero(cov & own))
    return RenderOutput(lin, depth, ir, obj_index, visible, alone)


def _floor_shadow(obj: SceneObject, X: np.ndarray, Y: np.ndarray, shadow: np.ndarray,
                  bb: tuple[int, int, int, int]) -> None:
    """Soft contact shadow of an object's footprint (ambient occlusion under pallets and boxes).

    Works on the half-resolution floor grid, inside the object's (full-resolution) image box
    grown downwards and sideways by a margin.
    """
    h2, w2 = shadow.shape
    v0, v1, u0, u1 = bb
    gv, gu = max(4, (v1 - v0) // 4), max(4, (u1 - u0) // 4)
    r0, r1 = max(0, v0 // 2 - gv), min(h2, v1 // 2 + 2 * gv)
    c0, c1 = max(0, u0 // 2 - gu), min(w2, u1 // 2 + gu)
    if r0 >= r1 or c0 >= c1:
        return
    mins = np.min([b.min_mm for b in obj.boxes], axis=0)
    maxs = np.max([b.max_mm for b in obj.boxes], axis=0)
    margin = np.float32(min(250.0, 0.25 * (maxs[2] - mins[2]) + 40))
    p = obj.placement
    c, s = math.cos(math.radians(p.yaw_deg)), math.sin(math.radians(p.yaw_deg))
    with np.errstate(invalid="ignore", over="ignore"):
        dx = X[r0:r1, c0:c1] - np.float32(p.depth_mm)
        dy = Y[r0:r1, c0:c1] - np.float32(p.offset_mm)
        lx = np.float32(c) * dx + np.float32(s) * dy
        ly = np.float32(c) * dy - np.float32(s) * dx
        ox = np.maximum(np.maximum(np.float32(mins[0]) - lx, lx - np.float32(maxs[0])), 0)
        oy = np.maximum(np.maximum(np.float32(mins[1]) - ly, ly - np.float32(maxs[1])), 0)
        d = np.sqrt(ox * ox + oy * oy)
        # inside the footprint: dark (light blocked by the deck); outside: falls off over `margin`
        occl = np.where(d == 0, np.float32(0.62), np.float32(0.45) * np.clip(1 - d / margin, 0, 1) ** 2)
    occl[~np.isfinite(occl)] = 0
    shadow[r0:r1, c0:c1] *= 1.0 - occl
