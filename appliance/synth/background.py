"""Sampling of everything that is not the target: floor, walls, racks, clutter, occluders, light, sensor."""

from __future__ import annotations

import math

import numpy as np

from appliance.domain import Pose
from appliance.synth.scene import (Appearance, Box, DepthNoise, Floor, Lighting, Marking, SceneObject, Wall,
                                   _choice, _u, footprint, rects_overlap, srgb_to_linear)

FLOOR_COLOURS = [(150, 150, 146), (120, 122, 120), (170, 168, 160), (95, 110, 100), (110, 120, 115),
                 (130, 130, 140), (90, 90, 92), (160, 150, 130)]
WALL_COLOURS = [(210, 210, 205), (190, 195, 200), (170, 170, 165), (225, 220, 205), (140, 150, 160),
                (120, 125, 130), (200, 200, 190)]
DADO_COLOURS = [(60, 90, 140), (80, 80, 80), (150, 150, 150), (60, 110, 80), (200, 200, 200), (110, 60, 50)]
MARKING_COLOURS = [(225, 190, 30), (235, 235, 230), (230, 120, 30), (40, 90, 170), (200, 40, 40), (40, 140, 70)]
RACK_UPRIGHT = [(40, 80, 160), (60, 60, 64), (200, 200, 200), (40, 110, 180)]
RACK_BEAM = [(230, 110, 30), (220, 150, 40), (200, 60, 40)]
CARDBOARD = [(190, 150, 100), (170, 130, 85), (200, 170, 120), (150, 120, 85)]
BIN_COLOURS = [(40, 90, 170), (200, 60, 40), (60, 140, 80), (210, 190, 60), (70, 70, 74), (230, 230, 230)]
CLOTHES = [(30, 30, 40), (40, 50, 90), (200, 90, 30), (220, 200, 40), (60, 60, 60), (100, 30, 30)]


def _app(rgb255, fine=0.05, grain=0.0, dirt=0.0, stereo=1.0) -> Appearance:
    rgb = srgb_to_linear(rgb255)
    return Appearance(rgb, grain=grain, fine=fine, dirt=dirt, dirt_rgb=tuple(0.45 * c for c in rgb), stereo=stereo)


def sample_floor(rng: np.random.Generator, target: Pose, target_width: float) -> Floor:
    markings: list[Marking] = []
    colour = srgb_to_linear(_choice(rng, MARKING_COLOURS))
    width = _u(rng, 50, 120)
    wear = _u(rng, 0.0, 0.6)
    if rng.random() < 0.5:   # lane lines along the approach direction
        for side in (-1, 1):
            y = target.offset_mm + side * _u(rng, 700, 3000)
            markings.append(Marking(-1e5, 1e5, y - width / 2, y + width / 2, colour, wear))
    if rng.random() < 0.35:  # outline of the buffer place around the carrier
        m = _u(rng, 100, 500)
        x0, x1 = target.depth_mm - m, target.depth_mm + 1300 + m
        y0, y1 = target.offset_mm - target_width / 2 - m, target.offset_mm + target_width / 2 + m
        for r in ((x0, x1, y0 - width, y0), (x0, x1, y1, y1 + width), (x0 - width, x0, y0, y1)):
            markings.append(Marking(*r, colour, wear))
    if rng.random() < 0.2:   # a crosswise stop line
        x = target.depth_mm - _u(rng, 150, 800)
        markings.append(Marking(x - width, x, -1e5, 1e5, srgb_to_linear(_choice(rng, MARKING_COLOURS)), wear))
    if rng.random() < 0.15:  # a wide hatched-looking walkway band
        y = _u(rng, -4000, 4000)
        markings.append(Marking(-1e5, 1e5, y, y + _u(rng, 600, 1200), srgb_to_linear((90, 140, 90)), wear))
    base = srgb_to_linear(_choice(rng, FLOOR_COLOURS))
    base = tuple(float(c * _u(rng, 0.75, 1.2)) for c in base)
    return Floor(base, fine=_u(rng, 0.04, 0.18), coarse=_u(rng, 0.02, 0.12), stains=_u(rng, 0.0, 0.6),
                 joint_spacing_mm=_u(rng, 2500, 6000) if rng.random() < 0.6 else 0.0, markings=tuple(markings))


def sample_walls(rng: np.random.Generator, far_x: float) -> tuple[Wall, ...]:
    def wall(p: Pose) -> Wall:
        return Wall(p, srgb_to_linear(_choice(rng, WALL_COLOURS)), srgb_to_linear(_choice(rng, DADO_COLOURS)),
                    _u(rng, 0, 1500) if rng.random() < 0.6 else 0.0)
    walls = [wall(Pose(far_x + _u(rng, 1000, 9000), _u(rng, -2000, 2000), _u(rng, -6, 6)))]
    for side in (-1, 1):
        if rng.random() < 0.55:
            walls.append(wall(Pose(0.0, side * _u(rng, 2500, 8000), side * 90.0 + _u(rng, -4, 4))))
    return tuple(walls)


def rack_object(rng: np.random.Generator, placement: Pose) -> SceneObject:
    """A pallet rack: uprights, beams and goods on the beams (boxes, never carriers)."""
    up = _app(_choice(rng, RACK_UPRIGHT), fine=0.03, stereo=0.9)
    beam = _app(_choice(rng, RACK_BEAM), fine=0.03, stereo=0.9)
    card = _app(_choice(rng, CARDBOARD), fine=0.08, dirt=0.1)
    wrap = _app((200, 200, 205), fine=0.15, stereo=0.8)
    bays, bay_w, depth = int(rng.integers(1, 4)), _u(rng, 1800, 2800), _u(rng, 800, 1100)
    height = _u(rng, 2000, 6000)
    levels = [lv for lv in np.arange(_u(rng, 150, 400), height - 300, _u(rng, 1200, 1800))]
    boxes: list[Box] = []
    for i in range(bays + 1):
        y = -bays * bay_w / 2 + i * bay_w
        for x in (0.0, depth - 90):
            boxes.append(Box((x, y - 40, 0), (x + 90, y + 40, height), 0))
    for lv in levels:
        for i in range(bays):
            y0 = -bays * bay_w / 2 + i * bay_w + 40
            boxes.append(Box((0, y0, lv), (60, y0 + bay_w - 80, lv + 110), 1))
            if rng.random() < 0.8:   # goods on this bay
                gw = _u(rng, 600, bay_w - 200)
                gy = y0 + _u(rng, 50, bay_w - 130 - gw)
                gh = _u(rng, 300, 1000)
                boxes.append(Box((_u(rng, 20, 150), gy, lv + 110), (depth - _u(rng, 20, 100), gy + gw, lv + 110 + gh),
                                 int(rng.integers(2, 4))))
    return SceneObject("rack", placement, tuple(boxes), (up, beam, card, wrap), None, (_u(rng, 0, 1e4), 0.0))


def clutter_object(rng: np.random.Generator, placement: Pose) -> SceneObject:
    kind = rng.random()
    if kind < 0.55:   # cardboard boxes, sometimes stacked
        a = _app(_choice(rng, CARDBOARD), fine=0.08, dirt=_u(rng, 0, 0.3))
        w, d, h = _u(rng, 300, 800), _u(rng, 300, 800), _u(rng, 200, 700)
        boxes = [Box((0, -w / 2, 0), (d, w / 2, h), 0)]
        if rng.random() < 0.4:
            w2, d2 = w * _u(rng, 0.6, 1.0), d * _u(rng, 0.6, 1.0)
            boxes.append(Box((0, -w2 / 2, h), (d2, w2 / 2, h + _u(rng, 200, 500)), 0))
        return SceneObject("clutter", placement, tuple(boxes), (a,), None, (_u(rng, 0, 1e4), 0.0))
    if kind < 0.8:    # plastic bin or drum
        a = _app(_choice(rng, BIN_COLOURS), fine=0.02, stereo=0.75)
        w = _u(rng, 400, 700)
        return SceneObject("clutter", placement, (Box((0, -w / 2, 0), (w, w / 2, _u(rng, 500, 1000)), 0),), (a,))
    # machine / cabinet
    a = _app(_choice(rng, [(180, 180, 175), (90, 100, 110), (60, 120, 90), (220, 220, 215)]), fine=0.03)
    w, d, h = _u(rng, 600, 1800), _u(rng, 500, 1500), _u(rng, 1000, 2200)
    return SceneObject("clutter", placement, (Box((0, -w / 2, 0), (d, w / 2, h), 0),), (a,))


def occluder_object(rng: np.random.Generator, cam_xy: tuple[float, float], target: Pose, face_w: float,
                    face_h: float) -> SceneObject:
    """Something between camera and target that hides part of the face (box, post, person)."""
    kind = rng.random()
    if kind < 0.45:
        a = _app(_choice(rng, CARDBOARD + BIN_COLOURS), fine=0.06)
        w, d, h = _u(rng, 200, 600), _u(rng, 200, 500), _u(rng, max(150, face_h * 0.5), max(300, face_h * 1.5))
        boxes, apps = [Box((0, -w / 2, 0), (d, w / 2, h), 0)], (a,)
    elif kind < 0.7:
        a = _app(_choice(rng, [(220, 180, 30), (60, 60, 60), (200, 200, 200), (200, 60, 40)]), fine=0.03)
        w = _u(rng, 80, 250)
        boxes, apps, d = [Box((0, -w / 2, 0), (w, w / 2, 4000), 0)], (a,), w
    else:             # a person-like column: legs, body, head
        legs = _app(_choice(rng, CLOTHES), fine=0.05)
        body = _app(_choice(rng, CLOTHES), fine=0.05)
        skin = _app(_choice(rng, [(230, 190, 160), (180, 130, 100), (120, 80, 60)]), fine=0.02)
        w, d = _u(rng, 380, 500), _u(rng, 220, 320)
        hl, hb = _u(rng, 750, 900), _u(rng, 550, 700)
        boxes = [Box((0, -w / 2 + 20, 0), (d, -20, hl), 0), Box((0, 20, 0), (d, w / 2 - 20, hl), 0),
                 Box((0, -w / 2, hl), (d, w / 2, hl + hb), 1),
                 Box((d / 2 - 100, -90, hl + hb + 30), (d / 2 + 100, 90, hl + hb + 260), 2)]
        apps = (legs, body, skin)
    cx, cy = cam_xy
    x_far = target.depth_mm - d - 200 - abs(math.sin(math.radians(target.yaw_deg))) * face_w / 2
    x_near = max(cx + 300, 350)
    x = max(x_near, x_far - (x_far - x_near) * float(rng.random()) ** 2)  # mostly near the carrier
    # angular position: cover 10-50 % of the face from one side
    side = 1 if rng.random() < 0.5 else -1
    y_edge_face = target.offset_mm + side * face_w * (0.5 - _u(rng, 0.1, 0.5))
    y_edge = cy + (y_edge_face - cy) * (x + d / 2 - cx) / (target.depth_mm - cx)
    y = y_edge + side * w / 2
    return SceneObject("occluder", Pose(x, y, _u(rng, -20, 20)), tuple(boxes), apps, None,
                       (_u(rng, 0, 1e4), 0.0))


def place_background(rng: np.random.Generator, carriers: list[SceneObject], walls: tuple[Wall, ...],
                     target: Pose, corridor_w: float, clutter_max: int) -> list[SceneObject]:
    """Racks along walls and clutter boxes, kept off the carriers and the approach corridor."""
    out: list[SceneObject] = []
    taken = [footprint(c, 250) for c in carriers]
    corridor = np.array([[-1e4, target.offset_mm - corridor_w], [target.depth_mm, target.offset_mm - corridor_w],
                         [target.depth_mm, target.offset_mm + corridor_w], [-1e4, target.offset_mm + corridor_w]])
    taken.append(corridor)

    def free(obj: SceneObject) -> bool:
        fp = footprint(obj)
        return not any(rects_overlap(fp, t) for t in taken)

    for wall in walls:
        if rng.random() < 0.55:
            yaw = math.radians(wall.placement.yaw_deg)
            depth_off = _u(rng, 1200, 1600)
            along = _u(rng, -3000, 3000)
            # rack origin in front of the wall: back off along the wall normal, slide along it
            x = wall.placement.depth_mm - depth_off * math.cos(yaw) - along * math.sin(yaw)
            y = wall.placement.offset_mm - depth_off * math.sin(yaw) + along * math.cos(yaw)
            rack = rack_object(rng, Pose(x, y, wall.placement.yaw_deg))
            if free(rack):
                out.append(rack)
                taken.append(footprint(rack, 100))
    for _ in range(int(rng.integers(0, clutter_max + 1))):
        for _attempt in range(4):
            p = Pose(_u(rng, 800, target.depth_mm + 8000), target.offset_mm + _u(rng, -6000, 6000), _u(rng, -90, 90))
            obj = clutter_object(rng, p)
            if free(obj):
                out.append(obj)
                taken.append(footprint(obj, 100))
                break
    return out


def sample_lighting(rng: np.random.Generator) -> Lighting:
    elev, azim = math.radians(_u(rng, 35, 88)), _u(rng, -math.pi, math.pi)
    direction = (math.cos(elev) * math.cos(azim), math.cos(elev) * math.sin(azim), math.sin(elev))
    wb = (_u(rng, 0.8, 1.2), 1.0, _u(rng, 0.8, 1.25))
    return Lighting(direction, diffuse=_u(rng, 0.4, 1.0), ambient=_u(rng, 0.2, 0.6),
                    exposure=float(math.exp(rng.normal(0.35, 0.4))), white_balance=wb,
                    vignette=_u(rng, 0.0, 0.45), noise=_u(rng, 0.003, 0.025), blur_px=_u(rng, 0.0, 1.1))


def sample_depth_noise(rng: np.random.Generator) -> DepthNoise:
    return DepthNoise(sigma_disp_px=_u(rng, 0.05, 0.1), sigma_corr_px=_u(rng, 0.0, 0.06),
                      min_range_mm=_u(rng, 400, 520), max_range_mm=_u(rng, 6000, 10000),
                      fatten_px=int(rng.integers(0, 4)), flying_prob=_u(rng, 0.1, 0.6),
                      dark_threshold=_u(rng, 0.004, 0.03), speckle=_u(rng, 0.0, 0.005))


FILM = [(215, 215, 220), (200, 205, 210), (60, 60, 65)]


def load_object(rng: np.random.Generator, ct, placement: Pose) -> SceneObject:
    """Goods on (or in) a carrier: boxes, stretch-wrapped stacks, crates. Kept inside the
    carrier's outline, so the front face stays as the catalogue describes it."""
    w, L, h = ct.face.width_mm, ct.length_mm, ct.face.height_mm
    if ct.see_through:        # mesh box: goods inside, seen through the mesh
        x0, x1, y0, y1, z0, zmax = 60.0, L - 60, -w / 2 + 50, w / 2 - 50, 190.0, h - 60
    elif h < 200:             # pallet: goods on the deck, set back a little from the front edge
        x0, x1 = _u(rng, 0, 60), L - _u(rng, 0, 60)
        y0, y1 = -w / 2 + _u(rng, 0, 60), w / 2 - _u(rng, 0, 60)
        z0, zmax = h, h + _u(rng, 300, 1600)
    else:                     # small load carrier: parts inside, below the rim
        x0, x1, y0, y1, z0, zmax = 20.0, L - 20, -w / 2 + 20, w / 2 - 20, 8.0, h - 20
    kind = rng.random()
    if kind < 0.4:
        a = _app(_choice(rng, CARDBOARD), fine=0.08, dirt=_u(rng, 0, 0.2))
    elif kind < 0.7:
        a = _app(_choice(rng, FILM), fine=_u(rng, 0.1, 0.3), stereo=0.6)
    else:
        a = _app(_choice(rng, BIN_COLOURS + [(150, 150, 150)]), fine=0.03, stereo=0.8)
    nx, ny = int(rng.integers(1, 3)), int(rng.integers(1, 3))
    boxes = []
    dx, dy = (x1 - x0) / nx, (y1 - y0) / ny
    for i in range(nx):
        for j in range(ny):
            if rng.random() < 0.15 and nx * ny > 1:
                continue
            top = z0 + (zmax - z0) * _u(rng, 0.4, 1.0)
            gap = 0.0 if nx * ny == 1 else _u(rng, 0, 20)
            boxes.append(Box((x0 + i * dx + gap, y0 + j * dy + gap, z0), (x0 + (i + 1) * dx - gap, y0 + (j + 1) * dy - gap,
                                                                        top), 0,
                             tint=(float(_u(rng, 0.9, 1.1)),) * 3))
    if not boxes:
        boxes.append(Box((x0, y0, z0), (x1, y1, zmax), 0))
    return SceneObject("load", placement, tuple(boxes), (a,), None, (_u(rng, 0, 1e4), 0.0))
