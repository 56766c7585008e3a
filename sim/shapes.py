"""Obstacles (seed section E): the `Shape2D` base, `Plane2D` (half-plane) and `Rect`, and their packed table.

Contract. A shape answers three questions, for one point or many:
- `collision(points)`: which points are inside the solid (strictly inside a Rect; strictly past a Plane2D).
- `response(old_pos, old_vel, new_pos, new_vel, friction)`: for one point that is inside, the corrected position
  (the projection onto the chosen face), the response velocity, and the face's outward normal. The rule is the
  seed's (section D): if the new velocity points out of the face (v_new . n > 0) it is kept; otherwise the OLD
  velocity's normal component is reversed, multiplied by `friction` and added to the NEW velocity's tangential
  component (see `response_velocity`).
- `intersect(xmin, ymin, xmax, ymax)`: does the solid's interior overlap that closed axis-aligned box (used to
  give each partition cell its obstacle list).

A rectangle standing on an axis-aligned plane (a box on the floor) meets particles as if it reached through
that plane (`seated`): a particle the plane holds exactly on its surface is inside the box, not on its face.
These classes are the readable statement of the rule and the public API. The compiled kernels in
`sim.collision` read the same shapes, seated, as rows of a packed float64 table (`pack_shapes`): [kind, a, b, c, d] with
kind `ShapeKind.PLANE` (a, b = a point on it, c, d = unit outward normal) or `ShapeKind.RECT` (xmin, ymin,
xmax, ymax).
Tests hold both paths to the same results.
"""

from __future__ import annotations

import math

import numpy as np

from .codes import ShapeKind

# The kind column of the packed table is float64 like the rest of the row; kernels compare it with this.
PLANE_KIND = float(ShapeKind.PLANE)


class Shape2D:
    """Base class of obstacles. Subclasses implement the three methods below and `pack`."""

    def collision(self, points) -> np.ndarray:
        raise NotImplementedError

    def penetration(self, points) -> np.ndarray:
        """How deep each point is inside the solid (0 for points outside or on the surface)."""
        raise NotImplementedError

    def face(self, old_pos, new_pos):
        """The face that responds for a point now at `new_pos` that came from `old_pos`: (point, normal)."""
        raise NotImplementedError

    def response(self, old_pos, old_vel, new_pos, new_vel, friction):
        point, normal = self.face(old_pos, new_pos)
        pos = project_onto_plane(new_pos, point, normal)
        vel = response_velocity(old_vel, new_vel, normal, friction)
        return pos, vel, normal

    def intersect(self, xmin, ymin, xmax, ymax) -> bool:
        raise NotImplementedError

    def pack(self) -> tuple:
        raise NotImplementedError


def project_onto_plane(p, point, normal):
    """The closest point to `p` on the line through `point` with unit `normal`. Axis-aligned faces are set
    exactly (no rounding), so a projected point is never left a rounding error past the face."""
    p = np.asarray(p, dtype=np.float64)
    nx, ny = float(normal[0]), float(normal[1])
    if ny == 0.0:
        return np.array([point[0], p[1]])
    if nx == 0.0:
        return np.array([p[0], point[1]])
    d = (p[0] - point[0]) * nx + (p[1] - point[1]) * ny
    return np.array([p[0] - d * nx, p[1] - d * ny])


def response_velocity(old_vel, new_vel, normal, friction):
    """Seed D: keep the new velocity if it leaves the face; else reverse the old one's normal part, scale it by
    `friction` and add it back to the tangential part of the new velocity (the one just computed).

    The seed's words ("add back to horizontal component") leave open whose tangential part; the new one's is the
    reading that lets forces act along a face. Taking the old one's instead freezes a sliding particle's
    tangential speed for as long as it touches the face: the tangential forces' work is undone every step, and a
    10 x 10 block dropped onto the obstacles gained 10-230% of its energy in play over 1.2 s, at every dt from
    1e-4 down to 1.7e-5 (a rate independent of dt: power F_t v_t). With the new one's it gains under 1%."""
    n = np.asarray(normal, dtype=np.float64)
    new_vel = np.asarray(new_vel, dtype=np.float64)
    vn_new = new_vel @ n
    if vn_new > 0.0:
        return new_vel.copy()
    vn_old = np.asarray(old_vel, dtype=np.float64) @ n
    return new_vel - vn_new * n - friction * vn_old * n


class Plane2D(Shape2D):
    """The half-plane solid {x : (x - point) . normal < 0}; `normal` points to the free side (it is
    normalised). The floor is Plane2D((0, 0), (0, 1))."""

    def __init__(self, point, normal):
        self.point = np.asarray(point, dtype=np.float64).reshape(2)
        n = np.asarray(normal, dtype=np.float64).reshape(2)
        length = math.hypot(n[0], n[1])
        if not (math.isfinite(length) and length > 0 and np.all(np.isfinite(self.point))):
            raise ValueError("Plane2D needs a finite point and a non-zero finite normal")
        self.normal = n / length

    def signed_distance(self, points):
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return (pts - self.point) @ self.normal

    def collision(self, points):
        return self.signed_distance(points) < 0.0

    def penetration(self, points):
        return np.maximum(-self.signed_distance(points), 0.0)

    def face(self, old_pos, new_pos):
        return self.point, self.normal

    def intersect(self, xmin, ymin, xmax, ymax):
        corners = np.array([[xmin, ymin], [xmax, ymin], [xmin, ymax], [xmax, ymax]], dtype=np.float64)
        return bool(np.any(self.signed_distance(corners) < 0.0))

    def pack(self):
        return (ShapeKind.PLANE, self.point[0], self.point[1], self.normal[0], self.normal[1])

    def __repr__(self):
        return f"Plane2D(point={tuple(self.point)}, normal={tuple(self.normal)})"


class Rect(Shape2D):
    """The axis-aligned rectangle solid xmin < x < xmax, ymin < y < ymax (points on its edges are outside).

    The responding face comes from the 9 regions the rectangle cuts the plane into, by the OLD position: in the
    left, right, bottom or top region, that face; in a corner region, of the corner's two faces the one nearer to
    the NEW position (a tie goes to the bottom/top face, so a particle falling exactly onto a corner lands on
    it). A particle whose old position was inside too (it started there) leaves by the face nearest its new
    position.
    """

    def __init__(self, xmin, ymin, xmax, ymax):
        vals = [float(v) for v in (xmin, ymin, xmax, ymax)]
        if not all(math.isfinite(v) for v in vals) or not (vals[0] < vals[2] and vals[1] < vals[3]):
            raise ValueError("Rect needs finite xmin < xmax and ymin < ymax")
        self.xmin, self.ymin, self.xmax, self.ymax = vals

    def collision(self, points):
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return (p[:, 0] > self.xmin) & (p[:, 0] < self.xmax) & (p[:, 1] > self.ymin) & (p[:, 1] < self.ymax)

    def penetration(self, points):
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        depth = np.minimum.reduce([p[:, 0] - self.xmin, self.xmax - p[:, 0], p[:, 1] - self.ymin,
                                   self.ymax - p[:, 1]])
        return np.maximum(depth, 0.0)

    def faces(self):
        """The four faces as (point, outward normal), in the order left, right, bottom, top."""
        return [((self.xmin, 0.0), (-1.0, 0.0)), ((self.xmax, 0.0), (1.0, 0.0)),
                ((0.0, self.ymin), (0.0, -1.0)), ((0.0, self.ymax), (0.0, 1.0))]

    def face(self, old_pos, new_pos):
        ox, oy = float(old_pos[0]), float(old_pos[1])
        nx, ny = float(new_pos[0]), float(new_pos[1])
        col = -1 if ox <= self.xmin else (1 if ox >= self.xmax else 0)
        row = -1 if oy <= self.ymin else (1 if oy >= self.ymax else 0)
        left, right, bottom, top = self.faces()
        x_face = left if col < 0 else right
        y_face = bottom if row < 0 else top
        if col != 0 and row == 0:
            return x_face
        if row != 0 and col == 0:
            return y_face
        if col != 0 and row != 0:
            dist_x = abs(nx - x_face[0][0])
            dist_y = abs(ny - y_face[0][1])
            return x_face if dist_x < dist_y else y_face
        # Old position inside as well: leave by the nearest face (ties in the order left, right, bottom, top).
        dists = [nx - self.xmin, self.xmax - nx, ny - self.ymin, self.ymax - ny]
        return (left, right, bottom, top)[int(np.argmin(dists))]

    def intersect(self, xmin, ymin, xmax, ymax):
        return bool(self.xmin < xmax and self.xmax > xmin and self.ymin < ymax and self.ymax > ymin)

    def pack(self):
        return (ShapeKind.RECT, self.xmin, self.ymin, self.xmax, self.ymax)

    def __repr__(self):
        return f"Rect({self.xmin}, {self.ymin}, {self.xmax}, {self.ymax})"


MAX_SHAPES = 63  # the kernels keep a cell's obstacle list as the bits of one int64
SEAT_DEPTH = 1e6  # how far a seated rectangle reaches into the plane it stands on (see `seated`)


def seated(shapes) -> list:
    """The shapes as the collision rule meets them: each Rect that reaches the surface of an axis-aligned Plane2D
    from its free side (a box standing on the floor, or against a wall) reaches SEAT_DEPTH into that plane's
    solid instead, the same box above the surface. Why: the plane holds a particle exactly on its surface (the
    floor's response puts it at y = 0), which is the box's face too, and on a face is outside the open
    rectangle, so a particle sliding along the floor went through the box standing on it (in the seed's scene,
    from t = 2.53 s on). Seated, such a particle is inside and meets the box's side. Order and count are kept
    (events name shapes by index)."""
    shapes = list(shapes)
    planes = [s for s in shapes if isinstance(s, Plane2D)]
    out = []
    for s in shapes:
        if isinstance(s, Rect):
            xmin, ymin, xmax, ymax = s.xmin, s.ymin, s.xmax, s.ymax
            for plane in planes:
                (px, py), (nx, ny) = plane.point, plane.normal
                if nx == 0.0 and ny > 0.0 and ymin <= py < ymax:
                    ymin = min(ymin, py - SEAT_DEPTH)
                elif nx == 0.0 and ny < 0.0 and ymin < py <= ymax:
                    ymax = max(ymax, py + SEAT_DEPTH)
                elif ny == 0.0 and nx > 0.0 and xmin <= px < xmax:
                    xmin = min(xmin, px - SEAT_DEPTH)
                elif ny == 0.0 and nx < 0.0 and xmin < px <= xmax:
                    xmax = max(xmax, px + SEAT_DEPTH)
            if (xmin, ymin, xmax, ymax) != (s.xmin, s.ymin, s.xmax, s.ymax):
                s = Rect(xmin, ymin, xmax, ymax)
        out.append(s)
    return out


def pack_shapes(shapes) -> np.ndarray:
    """The (M, 5) float64 table the kernels read; row m is shape m, as `seated` gives it."""
    shapes = list(shapes)
    if len(shapes) > MAX_SHAPES:
        raise ValueError(f"at most {MAX_SHAPES} obstacles are supported, got {len(shapes)}")
    for m, s in enumerate(shapes):
        if not isinstance(s, Shape2D):
            raise TypeError(f"obstacle {m} is not a Shape2D: {s!r}")
    table = np.zeros((len(shapes), 5), dtype=np.float64)
    for m, s in enumerate(seated(shapes)):
        table[m] = s.pack()
    return table
