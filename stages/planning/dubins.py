"""Dubins paths (forward-only, curvature-bounded) in a right-handed frame (x right, y up, theta CCW).

A path is up to three segments ``(curvature, length)``; curvature +1/R turns left, -1/R
right, 0 goes straight. Every candidate word (LSL, RSR, LSR, RSL, RLR, LRL) is computed from
the classical closed forms and then *verified* by integrating it: a word whose end misses the
goal pose is discarded, so a slip in a formula can cost optimality but never correctness.
"""

from __future__ import annotations

import math

import numba
import numpy as np

TWO_PI = 2.0 * math.pi


@numba.njit(cache=True)
def _mod2pi(a: float) -> float:
    r = a - TWO_PI * math.floor(a / TWO_PI)
    return 0.0 if TWO_PI - r < 1e-9 else r


@numba.njit(cache=True)
def arc_end(x: float, y: float, th: float, kappa: float, s: float) -> tuple[float, float, float]:
    """Pose after driving arc length ``s`` (negative = reverse) at curvature ``kappa``."""
    if abs(kappa) < 1e-12:
        return x + s * math.cos(th), y + s * math.sin(th), th
    th2 = th + kappa * s
    return x + (math.sin(th2) - math.sin(th)) / kappa, y - (math.cos(th2) - math.cos(th)) / kappa, th2


@numba.njit(cache=True)
def dubins_pose(x0, y0, th0, x1, y1, th1, radius, segs):  # noqa: ANN001, ANN201
    """Shortest verified Dubins path between two poses; fills ``segs`` (3, 2); returns its length or inf."""
    dx, dy = x1 - x0, y1 - y0
    d = math.hypot(dx, dy) / radius
    phi = math.atan2(dy, dx)
    a = _mod2pi(th0 - phi)
    b = _mod2pi(th1 - phi)
    sa, sb, ca, cb = math.sin(a), math.sin(b), math.cos(a), math.cos(b)
    cab = math.cos(a - b)
    best = np.inf
    k = 1.0 / radius
    cand = np.zeros((3, 2))
    for word in range(6):
        t = p = q = -1.0
        if word == 0:  # LSL
            p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
            if p2 >= -1e-9:
                tmp = math.atan2(cb - ca, d + sa - sb)
                t, p, q = _mod2pi(-a + tmp), math.sqrt(max(p2, 0.0)), _mod2pi(b - tmp)
            signs = (1.0, 0.0, 1.0)
        elif word == 1:  # RSR
            p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
            if p2 >= -1e-9:
                tmp = math.atan2(ca - cb, d - sa + sb)
                t, p, q = _mod2pi(a - tmp), math.sqrt(max(p2, 0.0)), _mod2pi(-b + tmp)
            signs = (-1.0, 0.0, -1.0)
        elif word == 2:  # LSR
            p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
            if p2 >= -1e-9:
                p = math.sqrt(max(p2, 0.0))
                tmp = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
                t, q = _mod2pi(-a + tmp), _mod2pi(-b + tmp)
            signs = (1.0, 0.0, -1.0)
        elif word == 3:  # RSL
            p2 = -2 + d * d + 2 * cab - 2 * d * (sa + sb)
            if p2 >= -1e-9:
                p = math.sqrt(max(p2, 0.0))
                tmp = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
                t, q = _mod2pi(a - tmp), _mod2pi(b - tmp)
            signs = (-1.0, 0.0, 1.0)
        elif word == 4:  # RLR
            tmp = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8
            if abs(tmp) <= 1 + 1e-9:
                p = _mod2pi(TWO_PI - math.acos(min(1.0, max(-1.0, tmp))))
                t = _mod2pi(a - math.atan2(ca - cb, d - sa + sb) + p / 2)
                q = _mod2pi(a - b - t + p)
            signs = (-1.0, 1.0, -1.0)
        else:  # LRL
            tmp = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8
            if abs(tmp) <= 1 + 1e-9:
                p = _mod2pi(TWO_PI - math.acos(min(1.0, max(-1.0, tmp))))
                t = _mod2pi(-a - math.atan2(ca - cb, d + sa - sb) + p / 2)
                q = _mod2pi(b - a - t + p)
            signs = (1.0, -1.0, 1.0)
        if t < 0 or p < 0 or q < 0:
            continue
        total = (t + p + q) * radius
        if total >= best:
            continue
        lengths = (t * radius, p * radius, q * radius)
        x, y, th = x0, y0, th0
        for i in range(3):
            cand[i, 0] = signs[i] * k
            cand[i, 1] = lengths[i]
            x, y, th = arc_end(x, y, th, cand[i, 0], cand[i, 1])
        dth = abs(_mod2pi(th - th1 + math.pi) - math.pi)
        if math.hypot(x - x1, y - y1) < 1e-6 * max(1.0, radius) + 1e-6 and dth < 1e-6:
            best = total
            segs[:, :] = cand
    return best


@numba.njit(cache=True)
def dubins_point(x0, y0, th0, x1, y1, radius, segs):  # noqa: ANN001, ANN201
    """Shortest turn-then-straight path to a point (no final heading); fills ``segs``; length or inf.

    Only points outside both turning circles are served (there a turn-straight path is the
    optimum); inside one, inf is returned and the caller falls back to the Euclidean bound.
    """
    c, s = math.cos(th0), math.sin(th0)
    fx = (x1 - x0) * c + (y1 - y0) * s  # goal in the car frame: forward
    ly = -(x1 - x0) * s + (y1 - y0) * c  # left
    best = np.inf
    for side in (1.0, -1.0):
        cy = side * radius  # circle centre (0, cy)
        d = math.hypot(fx, ly - cy)
        if d < radius:
            return np.inf
        phi = math.atan2(side * (ly - cy), fx)  # mirrored so that both sides read as a left turn
        psi = phi - math.acos(radius / d)
        arc = _mod2pi(psi + math.pi / 2)
        straight = math.sqrt(max(d * d - radius * radius, 0.0))
        total = radius * arc + straight
        if total < best:
            best = total
            segs[0, 0] = side / radius
            segs[0, 1] = radius * arc
            segs[1, 0] = 0.0
            segs[1, 1] = straight
            segs[2, 0] = 0.0
            segs[2, 1] = 0.0
    return best
