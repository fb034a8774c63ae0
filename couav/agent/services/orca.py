"""Reciprocal velocity obstacles with one passing side: the rule every agent applies alike.

Optimal reciprocal collision avoidance (ORCA; van den Berg, Guy, Lin and Manocha, "Reciprocal
n-body collision avoidance", ISRR 2009, and their RVO2 library): for every pair about to come
closer than a radius, each of the two takes half of the smallest change of their relative
velocity that avoids it, as a half-plane of permitted velocities; a small linear program picks
the velocity closest to the preferred one inside all of them. Two agents that see the same
statuses compute mirror-image halves, so the pair resolves without talking.

One change makes it a traffic rule: ORCA takes the cheaper side of the velocity obstacle, and
for a pair met head-on (or four UAVs meeting at one point) the two sides cost the same, so which
one is taken hangs on measurement noise, and an agent whose view differs a little from its
neighbour's may take the other: the pair then pushes against itself, slows down and deadlocks
(the radial "cut-off" projection of ORCA does the same from far away). Here a pair whose
relative velocity is inside the obstacle always takes its **right** leg: each UAV keeps the
other on its left, as traffic keeps right. The rule holds under a sign flip of every input (for
the other UAV of the pair both relative position and relative velocity change sign), so both
compute the same side, and n UAVs meeting at a point go round it counter-clockwise as on a
roundabout. A pair already passing clear on its left keeps that side (its left leg bounds it).

Pure functions on plain floats and numpy arrays; the linear programs are RVO2's
(``linearProgram1-3``), in two dimensions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

EPS = 1e-9

Line = tuple[float, float, float, float]
"""A half-plane of permitted velocities: a point (px, py) and a unit direction (dx, dy); the
permitted side is the left of the direction."""


def _det(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


def pair_line(
    rel_pos: Sequence[float],
    rel_vel: Sequence[float],
    own_vel: Sequence[float],
    radius: float,
    share: float,
    escape_s: float,
    hard_radius: float = 0.0,
) -> tuple[Line, str]:
    """The ORCA half-plane for our velocity against one neighbour, and which side it takes
    (``right``, ``left``, ``keep`` or ``apart``).

    ``rel_pos``: the neighbour's position minus ours; ``rel_vel``: our velocity minus the
    neighbour's; ``share``: our part of the avoidance (1/2 between two agents that both avoid, 1
    against one that does not). Within ``radius`` already, a pair no closer than
    ``hard_radius`` only may not close in (``keep``: two UAVs hovering a little inside the
    radius stay where they are); closer than that, it gets apart within ``escape_s``."""
    px, py = float(rel_pos[0]), float(rel_pos[1])
    vx, vy = float(rel_vel[0]), float(rel_vel[1])
    dist_sq = px * px + py * py
    r_sq = radius * radius
    if r_sq >= dist_sq > hard_radius * hard_radius:
        dist = math.sqrt(dist_sq)
        nx, ny = px / dist, py / dist
        closing = max(vx * nx + vy * ny, 0.0)
        return (
            float(own_vel[0]) - share * closing * nx,
            float(own_vel[1]) - share * closing * ny,
            -ny,
            nx,
        ), "keep"
    if dist_sq > r_sq:
        leg = math.sqrt(dist_sq - r_sq)
        # the obstacle's two legs, as unit vectors from the apex outward
        lx, ly = (px * leg - py * radius) / dist_sq, (px * radius + py * leg) / dist_sq
        rx, ry = (px * leg + py * radius) / dist_sq, (-px * radius + py * leg) / dist_sq
        if _det(lx, ly, vx, vy) > 0.0:  # clear of the obstacle on its left: keep it so
            dx, dy, side = lx, ly, "left"
        else:  # inside, or clear on the right: the right leg bounds it
            dx, dy, side = -rx, -ry, "right"
        dot = vx * dx + vy * dy
        ux, uy = dot * dx - vx, dot * dy - vy
    else:  # closer than the radius: apart, within escape_s
        inv = 1.0 / escape_s
        wx, wy = vx - inv * px, vy - inv * py
        wl = math.hypot(wx, wy)
        if wl < EPS:
            wx, wy, wl = -px, -py, max(math.sqrt(dist_sq), EPS)
        ux_, uy_ = wx / wl, wy / wl
        dx, dy = uy_, -ux_
        ux, uy = (radius * inv - wl) * ux_, (radius * inv - wl) * uy_
        side = "apart"
    return (
        float(own_vel[0]) + share * ux,
        float(own_vel[1]) + share * uy,
        dx,
        dy,
    ), side


def violates(line: Line, vx: float, vy: float, slack: float = 0.0) -> bool:
    """Whether velocity (vx, vy) is outside the half-plane by more than ``slack`` m/s."""
    px, py, dx, dy = line
    return _det(dx, dy, px - vx, py - vy) > -slack


def _lp1(
    lines: Sequence[Line],
    k: int,
    radius: float,
    opt: tuple[float, float],
    direction_opt: bool,
) -> tuple[float, float] | None:
    px, py, dx, dy = lines[k]
    dot = px * dx + py * dy
    disc = dot * dot + radius * radius - (px * px + py * py)
    if disc < 0.0:
        return None  # the speed circle lies outside this half-plane
    sq = math.sqrt(disc)
    t_left, t_right = -dot - sq, -dot + sq
    for i in range(k):
        qx, qy, ex, ey = lines[i]
        denom = _det(dx, dy, ex, ey)
        numer = _det(ex, ey, px - qx, py - qy)
        if abs(denom) <= EPS:
            if numer < 0.0:
                return None
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return None
    if direction_opt:
        t = t_right if opt[0] * dx + opt[1] * dy > 0.0 else t_left
    else:
        t = min(max(dx * (opt[0] - px) + dy * (opt[1] - py), t_left), t_right)
    return px + t * dx, py + t * dy


def _lp2(
    lines: Sequence[Line],
    radius: float,
    opt: tuple[float, float],
    direction_opt: bool,
) -> tuple[int, tuple[float, float]]:
    ox, oy = opt
    if direction_opt:
        result = (ox * radius, oy * radius)
    elif ox * ox + oy * oy > radius * radius:
        n = math.hypot(ox, oy)
        result = (ox / n * radius, oy / n * radius)
    else:
        result = (ox, oy)
    for i, (px, py, dx, dy) in enumerate(lines):
        if _det(dx, dy, px - result[0], py - result[1]) > 0.0:
            got = _lp1(lines, i, radius, opt, direction_opt)
            if got is None:
                return i, result
            result = got
    return len(lines), result


def _lp3(
    lines: Sequence[Line], begin: int, radius: float, result: tuple[float, float]
) -> tuple[float, float]:
    distance = 0.0
    for i in range(begin, len(lines)):
        px, py, dx, dy = lines[i]
        if _det(dx, dy, px - result[0], py - result[1]) > distance:
            proj: list[Line] = []
            for j in range(i):
                qx, qy, ex, ey = lines[j]
                det = _det(dx, dy, ex, ey)
                if abs(det) <= EPS:
                    if dx * ex + dy * ey > 0.0:
                        continue
                    point = (0.5 * (px + qx), 0.5 * (py + qy))
                else:
                    t = _det(ex, ey, px - qx, py - qy) / det
                    point = (px + t * dx, py + t * dy)
                nx, ny = ex - dx, ey - dy
                nn = math.hypot(nx, ny)
                if nn < EPS:
                    continue
                proj.append((point[0], point[1], nx / nn, ny / nn))
            fail, got = _lp2(proj, radius, (-dy, dx), True)
            if fail >= len(proj):
                result = got
            distance = _det(dx, dy, px - result[0], py - result[1])
    return result


def solve(lines: Sequence[Line], preferred: Sequence[float], max_speed: float) -> np.ndarray:
    """The velocity closest to ``preferred`` within ``max_speed`` and every half-plane; when
    none satisfies them all, the one that violates the worst of them least (RVO2)."""
    opt = (float(preferred[0]), float(preferred[1]))
    fail, result = _lp2(lines, max_speed, opt, False)
    if fail < len(lines):
        result = _lp3(lines, fail, max_speed, result)
    return np.array(result, float)


def closest_approach(rel_pos, rel_vel, horizon: float) -> tuple[float, float]:
    """``(t, d)``: when, within ``[0, horizon]`` s, two constant-velocity UAVs are closest, and
    how close. ``rel_vel`` is ours minus theirs (so the gap closes along ``rel_pos`` when the dot
    product is positive)."""
    p = np.asarray(rel_pos, float)
    v = -np.asarray(rel_vel, float)  # how the neighbour moves relative to us
    vv = float(v @ v)
    t = 0.0 if vv < 1e-12 else float(np.clip(-(p @ v) / vv, 0.0, horizon))
    return t, float(np.linalg.norm(p + v * t))
