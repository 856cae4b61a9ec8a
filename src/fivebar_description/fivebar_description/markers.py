"""
The RViz markers of the five-bar as plain data (model layer, no rclpy, no message types).

Every function returns markers as dicts with the fields of a
``visualization_msgs/Marker`` (``ns``, ``id``, ``action`` 'add' or 'delete', ``type`` 'sphere',
'arrow', 'line_strip', 'line_list' or 'triangle_list', ``position``, ``points``, ``scale``,
``color``); linkage_node turns them into messages in frame ``fivebar_base``. Namespaces:

* ``workspace``: the outline of the reachable workspace (:func:`workspace_outline`: the points
  where the kinematics library's checked inverse kinematics succeeds, within the joint limits
  and in the configured assembly), a line list;
* ``target``, ``end_effector``, ``trail``, ``force``: the controller's Cartesian target, the
  end-effector point, its recent path and the rendered force as an arrow
  (``fivebar/controller_state``);
* ``wall`` (id 0 the surface line, 1 a band on the solid side, 2 the normal) and ``spring``
  (id 0 the anchor, 1 the line to the end effector): the controller's haptic scene, from its
  parameters (:func:`scene_from_parameters`); a disabled effect is deleted.

Markers are drawn :data:`MARKER_Z` above the plane of the linkage so the links do not hide them.
"""

from collections import deque
from dataclasses import dataclass
import math
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

#: Height of every marker above the linkage plane (m).
MARKER_Z = 0.015
#: Names of the controller's parameters that make the drawn haptic scene.
SCENE_PARAMETERS = ('wall.enabled', 'wall.normal', 'wall.offset', 'spring.enabled',
                    'spring.anchor')
#: Width of the band drawn on the solid side of a wall (m) and length of its normal (m).
WALL_BAND = 0.01
WALL_NORMAL_LENGTH = 0.02
#: Forces below this are not drawn (N).
MIN_FORCE = 1e-6

COLOURS = {
    'workspace': (0.6, 0.6, 0.6, 0.8),
    'target': (1.0, 0.85, 0.0, 0.9),
    'end_effector': (0.9, 0.1, 0.1, 0.9),
    'trail': (0.8, 0.2, 0.8, 0.8),
    'force': (0.1, 0.8, 0.2, 1.0),
    'wall': (0.6, 0.1, 0.1, 1.0),
    'wall_contact': (1.0, 0.2, 0.2, 1.0),
    'wall_band': (0.6, 0.1, 0.1, 0.25),
    'spring': (0.1, 0.7, 0.9, 0.9),
}

Point2 = Tuple[float, float]
Marker = Dict[str, Any]


# ---------------------------------------------------------------------- marker dicts
def _p(x, y):
    return (float(x), float(y), MARKER_Z)


def marker(ns, marker_id, kind, points=(), position=(0.0, 0.0), scale=(0.0, 0.0, 0.0),
           colour='workspace'):
    """Return an 'add' marker dict (points and position are (x, y) in fivebar_base, m)."""
    return {'ns': ns, 'id': int(marker_id), 'action': 'add', 'type': kind,
            'position': _p(*position), 'points': [_p(x, y) for x, y in points],
            'scale': tuple(float(s) for s in scale), 'color': COLOURS[colour]}


def delete(ns, marker_id):
    """Return a 'delete' marker dict."""
    return {'ns': ns, 'id': int(marker_id), 'action': 'delete', 'type': 'sphere',
            'position': _p(0.0, 0.0), 'points': [], 'scale': (0.0, 0.0, 0.0),
            'color': (0.0, 0.0, 0.0, 0.0)}


# ---------------------------------------------------------------------- workspace
def reachable(kinematics, points):
    """
    Return where ``points`` (..., 2) (m) are in the workspace, as a bool array.

    The array form of :meth:`FiveBarKinematics.solve_inverse`'s answer ``ok``: y > 0, both
    chains reach, both motor angles (their representatives at or above the lower limits)
    within the joint limits, and the configured forward assembly gives the point back.
    """
    g = kinematics.geometry
    p = np.asarray(points, dtype=float)
    theta = kinematics.inverse(p)
    two_pi = 2.0 * math.pi
    with np.errstate(invalid='ignore'):
        t1 = g.theta1_min + np.mod(theta[..., 0] - g.theta1_min, two_pi)
        t2 = g.theta2_min + np.mod(theta[..., 1] - g.theta2_min, two_pi)
        ok = (p[..., 1] > 0.0) & (t1 <= g.theta1_max) & (t2 <= g.theta2_max)
        back = kinematics.forward(np.stack((t1, t2), axis=-1))
        ok &= np.hypot(back[..., 0] - p[..., 0], back[..., 1] - p[..., 1]) <= 1e-9
    return ok


def reach_bounds(geometry):
    """Return (xmin, xmax, ymin, ymax) (m): a box around everything the linkage can reach."""
    g = geometry
    r1, r2 = g.l1 + g.l2, g.l4 + g.l3
    return (min(-r1, g.l0 - r2), max(r1, g.l0 + r2), 0.0, max(r1, r2))


def _refine(kinematics, inside, outside, iterations):
    """Bisect each segment inside[i] -> outside[i] onto the workspace boundary."""
    a, b = np.array(inside, dtype=float), np.array(outside, dtype=float)
    for _ in range(iterations):
        mid = 0.5 * (a + b)
        ok = reachable(kinematics, mid)
        a[ok] = mid[ok]
        b[~ok] = mid[~ok]
    return 0.5 * (a + b)


def workspace_outline(kinematics, resolution=0.001):
    """
    Return the outline of the reachable workspace as segments ((x0, y0), (x1, y1)) (m).

    Marching squares over a grid of step ``resolution`` (m) covering :func:`reach_bounds`,
    on :func:`reachable`; each crossing of a grid edge is bisected onto the boundary (to
    about 1e-9 m), so the outline's points lie on the boundary, whatever the grid step.
    """
    xmin, xmax, ymin, ymax = reach_bounds(kinematics.geometry)
    step = float(resolution)
    xs = np.arange(xmin - step, xmax + 2.0 * step, step)
    ys = np.arange(ymin - step, ymax + 2.0 * step, step)
    grid = np.stack(np.meshgrid(xs, ys, indexing='ij'), axis=-1)  # [i, j] -> (x_i, y_j)
    inside = reachable(kinematics, grid)
    iterations = max(1, int(math.ceil(math.log2(step / 1e-10))))

    def crossings(a_mask, b_mask, a_pts, b_pts):
        """Return the refined boundary point of every edge whose ends differ (else NaN)."""
        out = np.full(a_pts.shape, np.nan)
        differ = a_mask != b_mask
        if np.any(differ):
            ins = np.where(a_mask[differ][:, None], a_pts[differ], b_pts[differ])
            outs = np.where(a_mask[differ][:, None], b_pts[differ], a_pts[differ])
            out[differ] = _refine(kinematics, ins, outs, iterations)
        return out

    # horizontal edges (i, j)-(i+1, j) and vertical edges (i, j)-(i, j+1)
    horizontal = crossings(inside[:-1, :], inside[1:, :], grid[:-1, :], grid[1:, :])
    vertical = crossings(inside[:, :-1], inside[:, 1:], grid[:, :-1], grid[:, 1:])
    a, b = inside[:-1, :-1], inside[1:, :-1]      # corners of cell (i, j): a b
    c, d = inside[1:, 1:], inside[:-1, 1:]        # (counter-clockwise)    d c
    cells = np.argwhere(~((a == b) & (b == c) & (c == d)))
    segments = []
    for i, j in cells:
        edges = {'bottom': horizontal[i, j], 'right': vertical[i + 1, j],
                 'top': horizontal[i, j + 1], 'left': vertical[i, j]}
        crossed = [name for name, point in edges.items() if not np.isnan(point[0])]
        if len(crossed) == 2:
            pairs = [tuple(crossed)]
        elif a[i, j]:  # a saddle: a and c inside, b and d outside
            pairs = [('bottom', 'left'), ('right', 'top')]
        else:          # b and d inside
            pairs = [('bottom', 'right'), ('top', 'left')]
        for first, second in pairs:
            p, q = edges[first], edges[second]
            segments.append(((float(p[0]), float(p[1])), (float(q[0]), float(q[1]))))
    return segments


def workspace_marker(segments):
    """Return the ``workspace`` line-list marker of :func:`workspace_outline`'s segments."""
    points = [point for segment in segments for point in segment]
    return marker('workspace', 0, 'line_list', points, scale=(0.0008, 0.0, 0.0))


# ---------------------------------------------------------------------- haptic scene
@dataclass(frozen=True)
class Scene:
    """The haptic scene to draw: a wall (unit normal, offset) and a spring anchor, or None."""

    wall: Optional[Tuple[Point2, float]] = None
    spring_anchor: Optional[Point2] = None


def _finite_pair(value):
    if isinstance(value, (str, bytes)) or not hasattr(value, '__len__') or len(value) != 2:
        raise ValueError(f'expected [x, y], got {value!r}')
    x, y = (float(v) for v in value)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f'expected finite [x, y], got {[x, y]}')
    return x, y


def scene_from_parameters(values: Mapping[str, Any]) -> Tuple[Scene, List[str]]:
    """
    Return the :class:`Scene` of the controller's parameter values, and the problems found.

    ``values``: {name: value} of :data:`SCENE_PARAMETERS` as the controller reports them (a
    name may be missing: the controller does not declare it). An effect is drawn when its
    ``enabled`` is true and its geometry is usable; otherwise it is not, and a problem (one
    line) is listed when it is enabled but unusable. As in the controller (HapticSetup), the
    wall normal is normalised and the offset kept: free space is n·p >= offset, n a unit
    vector.
    """
    problems = []
    wall = anchor = None
    if values.get('wall.enabled') is True:
        try:
            nx, ny = _finite_pair(values.get('wall.normal'))
            norm = math.hypot(nx, ny)
            if norm < 1e-9:
                raise ValueError('the normal is zero')
            offset = values.get('wall.offset')
            if isinstance(offset, bool) or not isinstance(offset, (int, float)) \
                    or not math.isfinite(offset):
                raise ValueError(f'wall.offset must be a finite number, got {offset!r}')
            wall = ((nx / norm, ny / norm), float(offset))
        except (TypeError, ValueError) as error:
            problems.append(f'wall not drawn: {error}')
    if values.get('spring.enabled') is True:
        try:
            anchor = _finite_pair(values.get('spring.anchor'))
        except (TypeError, ValueError) as error:
            problems.append(f'spring not drawn: spring.anchor {error}')
    return Scene(wall, anchor), problems


def clip_line(normal, offset, bounds):
    """
    Return the segment of the line n·p = offset inside the box ``bounds``, or None.

    ``normal`` a unit vector, ``bounds`` (xmin, xmax, ymin, ymax) (m).
    """
    nx, ny = normal
    px, py = nx * offset, ny * offset          # the line's point closest to the origin
    dx, dy = -ny, nx                           # its direction
    lo, hi = -math.inf, math.inf
    xmin, xmax, ymin, ymax = bounds
    for p, d, a, b in ((px, dx, xmin, xmax), (py, dy, ymin, ymax)):
        if abs(d) < 1e-12:
            if not a <= p <= b:
                return None
            continue
        t0, t1 = sorted(((a - p) / d, (b - p) / d))
        lo, hi = max(lo, t0), min(hi, t1)
    if not lo < hi:
        return None
    return (px + lo * dx, py + lo * dy), (px + hi * dx, py + hi * dy)


def wall_markers(scene: Scene, bounds, in_contact=False) -> List[Marker]:
    """Return the ``wall`` markers (surface, solid-side band, normal) or their deletion."""
    segment = None if scene.wall is None else clip_line(*scene.wall, bounds)
    if segment is None:
        return [delete('wall', 0), delete('wall', 1), delete('wall', 2)]
    (nx, ny), _ = scene.wall
    (x0, y0), (x1, y1) = segment
    bx, by = -WALL_BAND * nx, -WALL_BAND * ny  # into the wall
    band = [(x0, y0), (x1, y1), (x1 + bx, y1 + by),
            (x0, y0), (x1 + bx, y1 + by), (x0 + bx, y0 + by)]
    mx, my = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    return [
        marker('wall', 0, 'line_strip', [(x0, y0), (x1, y1)], scale=(0.002, 0.0, 0.0),
               colour='wall_contact' if in_contact else 'wall'),
        marker('wall', 1, 'triangle_list', band, scale=(1.0, 1.0, 1.0), colour='wall_band'),
        marker('wall', 2, 'arrow', [(mx, my), (mx + WALL_NORMAL_LENGTH * nx,
                                               my + WALL_NORMAL_LENGTH * ny)],
               scale=(0.0015, 0.004, 0.004), colour='wall'),
    ]


def spring_markers(scene: Scene, end_effector: Optional[Point2] = None) -> List[Marker]:
    """Return the ``spring`` markers (anchor, line to the end effector) or their deletion."""
    if scene.spring_anchor is None:
        return [delete('spring', 0), delete('spring', 1)]
    out = [marker('spring', 0, 'sphere', position=scene.spring_anchor,
                  scale=(0.006, 0.006, 0.006), colour='spring')]
    if end_effector is None:
        out.append(delete('spring', 1))
    else:
        out.append(marker('spring', 1, 'line_strip', [scene.spring_anchor, end_effector],
                          scale=(0.001, 0.0, 0.0), colour='spring'))
    return out


# ---------------------------------------------------------------------- controller state
@dataclass(frozen=True)
class ControllerView:
    """What the markers show of one ``fivebar_msgs/ControllerState``."""

    mode: str
    target: Point2
    end_effector: Point2
    force: Point2
    wall_penetration: float = 0.0


class Trail:
    """The end-effector's recent path: at most ``length`` points, ``min_step`` (m) apart."""

    def __init__(self, length=400, min_step=0.0005):
        """Create an empty trail."""
        self.min_step = float(min_step)
        self._points = deque(maxlen=int(length))

    def resize(self, length=None, min_step=None):
        """Change the length (keeping the newest points) or the step."""
        if length is not None:
            self._points = deque(self._points, maxlen=int(length))
        if min_step is not None:
            self.min_step = float(min_step)

    def add(self, point) -> bool:
        """Add ``point`` (x, y) if it is finite and far enough from the last one; say if so."""
        x, y = float(point[0]), float(point[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            return False
        if self._points:
            lx, ly = self._points[-1]
            if math.hypot(x - lx, y - ly) < self.min_step and self.min_step > 0.0:
                return False
        self._points.append((x, y))
        return True

    def clear(self):
        """Forget every point."""
        self._points.clear()

    @property
    def points(self) -> List[Point2]:
        """Return the points, oldest first."""
        return list(self._points)

    def __len__(self):
        """Return the number of points."""
        return len(self._points)


def _finite(point: Sequence[float]) -> bool:
    return all(math.isfinite(float(v)) for v in point)


def state_markers(view: Optional[ControllerView], trail_points: Sequence[Point2] = (),
                  force_scale=0.05) -> List[Marker]:
    """
    Return the ``target``, ``end_effector``, ``trail`` and ``force`` markers.

    Without a controller state (``view`` None) they are deleted; the target is not drawn in
    idle mode, the force arrow (length ``force_scale`` m per N, from the end effector) not
    below :data:`MIN_FORCE`; non-finite points are not drawn.
    """
    out = []
    if view is not None and view.mode != 'idle' and _finite(view.target):
        out.append(marker('target', 0, 'sphere', position=view.target,
                          scale=(0.008, 0.008, 0.008), colour='target'))
    else:
        out.append(delete('target', 0))
    if view is not None and _finite(view.end_effector):
        out.append(marker('end_effector', 0, 'sphere', position=view.end_effector,
                          scale=(0.006, 0.006, 0.006), colour='end_effector'))
    else:
        out.append(delete('end_effector', 0))
    if len(trail_points) >= 2:
        out.append(marker('trail', 0, 'line_strip', trail_points, scale=(0.001, 0.0, 0.0),
                          colour='trail'))
    else:
        out.append(delete('trail', 0))
    fx, fy = (0.0, 0.0) if view is None else view.force
    if view is not None and _finite(view.end_effector) and _finite(view.force) \
            and math.hypot(fx, fy) >= MIN_FORCE:
        ex, ey = view.end_effector
        out.append(marker('force', 0, 'arrow', [(ex, ey), (ex + force_scale * fx,
                                                           ey + force_scale * fy)],
                          scale=(0.002, 0.005, 0.006), colour='force'))
    else:
        out.append(delete('force', 0))
    return out
