"""
Kinematics of the five-bar: forward, inverse, passive angles, Jacobian, statics.

Plain numpy and ``math``, no ROS. Three layers over one set of closed forms:

* :func:`make_chain` builds the loop closure of one geometry as a plain-float function
  ``chain(θ1, θ2)`` (the one implementation of the closed forms below; a tuple of
  :data:`CHAIN_FIELDS`). :meth:`FiveBarKinematics.point`, the scalar fast path of the control
  loops, and the hot loop of ``fivebar_dynamics.plant`` take their values from it;
* the array functions (:meth:`FiveBarKinematics.forward`, ``inverse``, ``jacobian`` ...) take
  scalars or ``(..., 2)`` arrays and return NaN where a configuration does not exist. They
  evaluate :meth:`FiveBarKinematics.chain_arrays`, the same expressions as ``chain`` in the
  same order, written with numpy arrays (a numpy call on one configuration costs more than
  the whole scalar formula, a Python loop over a million does too); the tests check that the
  two, and the plant's, agree to 1e-12;
* the checked calls (:meth:`FiveBarKinematics.solve_forward`, ``solve_inverse``) take one point
  and never return NaN or raise on bad input: they answer with ``ok`` and a reason.

Loop closure (thesis ch. 2, derived anew rather than copied; the printed eq. 2.2 and 2.9 have
typos). With u(φ) = (cos φ, sin φ), n(φ) = (−sin φ, cos φ), O the origin and C = (l0, 0), the
elbows are A = O + l1·u(θ1) and B = C + l4·u(θ2), and the end-effector E closes the loop,
E = A + l2·u(ψ2) = B + l3·u(ψ3), ψ2 and ψ3 the absolute angles of the distal links.

Positions: with w = B − A and d = |w|, E is the intersection of the circles |E − A| = l2 and
|E − B| = l3 on the side ``fk_mode`` selects (+1: left of A→B),

    a = (l2² − l3² + d²) / (2d),   h = √(l2² − a²),
    u(ψ2) = (a·w + fk_mode·h·n(w)) / (l2·d)   with n(w) = (−w_y, w_x),
    E = A + l2·u(ψ2),   u(ψ3) = (E − B) / l3;

the mechanism assembles where d > 0 and a² ≤ l2². The joint angles at the elbows and between
the distal links follow from dot and cross products of unit vectors, without trigonometry:
sin(ψ2 − θ1) = n(θ1)·u(ψ2), cos(ψ2 − θ1) = u(θ1)·u(ψ2), the same at B with θ2 and ψ3, and
D = sin(ψ3 − ψ2) = u(ψ2) × u(ψ3); the angles ψ2, ψ3 themselves (atan2 of u(ψ2), u(ψ3)) are taken
only where they are asked for.

Velocities: differentiating the loop closure,

    l2 ψ̇2 n(ψ2) − l3 ψ̇3 n(ψ3) = Ḃ − Ȧ = l4 θ̇2 n(θ2) − l1 θ̇1 n(θ1);

projected on u(ψ3) and on u(ψ2) (n(ψ2)·u(ψ3) = D, n(ψ3)·u(ψ2) = −D) this gives dψ/dq,

    ∂ψ2/∂θ1 = −l1 n(θ1)·u(ψ3) / (l2 D)     ∂ψ2/∂θ2 = l4 n(θ2)·u(ψ3) / (l2 D)
    ∂ψ3/∂θ1 = −l1 n(θ1)·u(ψ2) / (l3 D)     ∂ψ3/∂θ2 = l4 n(θ2)·u(ψ2) / (l3 D)

and, from Ė = Ȧ + l2 ψ̇2 n(ψ2), the Jacobian Ė = J θ̇,

    J = [ l1 n(θ1) + l2 (∂ψ2/∂θ1) n(ψ2),  l2 (∂ψ2/∂θ2) n(ψ2) ].

Equivalently J = G⁻¹·diag(l1·sin(ψ2 − θ1), l4·sin(ψ3 − θ2)) with G = [u(ψ2)ᵀ; u(ψ3)ᵀ],
det G = D (project Ė on the link directions: u(ψ2)·Ė = u(ψ2)·Ȧ, u(ψ3)·Ė = u(ψ3)·Ḃ); the thesis'
gamma matrix (loop closure of the two serial sub-chains) is this same J. Singularities: a
chain stretched or folded (sin(ψ2 − θ1) = 0 or sin(ψ3 − θ2) = 0, J loses rank) and the distal
links collinear (D = 0, J blows up). ``make_chain(geometry, min_distal_sine)`` replaces D by
±max(|D|, min_distal_sine) in dψ/dq and J (the plant's last-resort guard; 0 for the library).

Passive angles follow the thesis (sec. 2.4, Fig. 2.4): θ4 is the joint angle at A between link 1
and link 2 (ψ2 − θ1), θ3 the joint angle at B between link 4 and link 3 (ψ3 − θ2), both wrapped to
(−π, π]. The thesis writes θ4 = π + e, which is the same angle modulo 2π.
"""

from dataclasses import dataclass, field
import math
from typing import Optional, Tuple

import numpy as np

from .geometry import FiveBarGeometry, GeometryError  # noqa: F401  (re-exported)

#: The values ``chain(θ1, θ2)`` returns, in order (m, rad, plain floats): cos/sin of θ1 and θ2;
#: the elbows A, B and their distance d = |B − A|; the end-effector E = (x, y); u(ψ2), u(ψ3);
#: D = sin(ψ3 − ψ2); sin/cos of ψ2 − θ1 (the joint at A) and of ψ3 − θ2 (the joint at B); D as
#: the velocity ratios use it, ±max(|D|, min_distal_sine); ∂ψ2/∂θ1, ∂ψ2/∂θ2, ∂ψ3/∂θ1, ∂ψ3/∂θ2;
#: J = ((j00, j01), (j10, j11)) = ∂(x, y)/∂(θ1, θ2).
CHAIN_FIELDS = ('c1', 's1', 'c2', 's2', 'ax', 'ay', 'bx', 'by', 'd', 'x', 'y',
                'u2x', 'u2y', 'u3x', 'u3y', 'sin_d', 'sin_a', 'cos_a', 'sin_b', 'cos_b',
                'sin_d_guarded', 'dpsi2_dt1', 'dpsi2_dt2', 'dpsi3_dt1', 'dpsi3_dt2',
                'j00', 'j01', 'j10', 'j11')
_CHAIN_X, _CHAIN_Y, _CHAIN_SIN_D = (CHAIN_FIELDS.index(name) for name in ('x', 'y', 'sin_d'))
# sin_d, sin_a, cos_a, sin_b, cos_b: the angles between links (for the singularity names)
_ANGLES = slice(CHAIN_FIELDS.index('sin_d'), CHAIN_FIELDS.index('cos_b') + 1)

# |AB| below this is taken as this in the scalar continuation (the elbows coincide).
_MIN_ELBOW_DISTANCE = 1e-9


def make_chain(geometry: FiveBarGeometry, min_distal_sine: float = 0.0,
               continuation: bool = False):
    """
    Return ``chain(θ1, θ2)``: the loop closure of ``geometry`` in plain floats (one home).

    ``chain`` returns the tuple of :data:`CHAIN_FIELDS` for motor angles θ1, θ2 (rad): the closed
    forms of the module docstring, evaluated with ``math`` on floats (no allocation but the
    tuple). ``min_distal_sine`` (in [0, 1)): D is replaced by ±max(|D|, floor) in dψ/dq and
    J (``sin_d_guarded``), so they stay bounded near collinear distal links; ``sin_d`` stays the
    true D. With 0 (the library's) and D exactly 0 they are ±inf or NaN.

    Where the mechanism does not assemble (d = 0 or a² > l2², or θ not finite) ``chain``
    returns None, or with ``continuation`` (the plant's) a continuation instead: h = 0 (E on
    the line AB, the distal links collinear) and d at least 1e-9 m, so that a simulation can
    integrate through such a state while its stops push it back.
    """
    geometry.validate()
    floor = float(min_distal_sine)
    if not (math.isfinite(floor) and 0.0 <= floor < 1.0):
        raise ValueError(f'min_distal_sine must be in [0, 1), got {min_distal_sine!r}')
    # the smallest positive float: an exactly zero D gives ±inf ratios, not ZeroDivisionError
    floor = max(floor, 5e-324)
    nfloor = -floor
    cont = bool(continuation)
    l0, l1, l2, l3, l4 = (float(geometry.l0), float(geometry.l1), float(geometry.l2),
                          float(geometry.l3), float(geometry.l4))
    mode = float(geometry.fk_mode)
    nl1 = -l1
    l2sq = l2 * l2
    l2l3 = l2 * l2 - l3 * l3
    inv_l2 = 1.0 / l2
    inv_l3 = 1.0 / l3
    dmin = _MIN_ELBOW_DISTANCE
    cos = math.cos
    sin = math.sin
    sqrt = math.sqrt

    def chain(t1, t2):
        # at most 30 values: CPython builds longer tuples markedly slower (the plant calls
        # this once per substep)
        c1 = cos(t1)
        s1 = sin(t1)
        c2 = cos(t2)
        s2 = sin(t2)
        ax = l1 * c1
        ay = l1 * s1
        bx = l0 + l4 * c2
        by = l4 * s2
        wx = bx - ax
        wy = by - ay
        d2 = wx * wx + wy * wy
        d = sqrt(d2)
        if d < dmin:  # the elbows (nearly) coincide
            if cont:
                d = dmin
            elif not d2 > 0.0:
                return None
        inv_d = 1.0 / d
        along = (l2l3 + d2) * 0.5 * inv_d
        h2 = l2sq - along * along
        if h2 > 0.0:
            sh = mode * sqrt(h2) * inv_d
        elif cont or h2 == 0.0:
            sh = 0.0
        else:  # the distal links cannot meet, or θ is not finite
            return None
        ad = along * inv_d
        u2x = (ad * wx - sh * wy) * inv_l2
        u2y = (ad * wy + sh * wx) * inv_l2
        x = ax + l2 * u2x
        y = ay + l2 * u2y
        u3x = (x - bx) * inv_l3
        u3y = (y - by) * inv_l3
        sin_d = u2x * u3y - u2y * u3x
        sin_a = c1 * u2y - s1 * u2x
        cos_a = c1 * u2x + s1 * u2y
        sin_b = c2 * u3y - s2 * u3x
        cos_b = c2 * u3x + s2 * u3y
        dd = sin_d
        if nfloor < dd < floor:
            dd = floor if dd >= 0.0 else -floor
        r2 = inv_l2 / dd
        r3 = inv_l3 / dd
        a21 = nl1 * (c1 * u3y - s1 * u3x) * r2
        a22 = l4 * sin_b * r2
        a31 = nl1 * sin_a * r3
        a32 = l4 * (c2 * u2y - s2 * u2x) * r3
        l2a21 = l2 * a21
        l2a22 = l2 * a22
        return (c1, s1, c2, s2, ax, ay, bx, by, d, x, y, u2x, u2y, u3x, u3y,
                sin_d, sin_a, cos_a, sin_b, cos_b, dd, a21, a22, a31, a32,
                -ay - l2a21 * u2y, -l2a22 * u2y, ax + l2a21 * u2x, l2a22 * u2x)

    return chain


def _wrap(angle):
    """Wrap angles to (−π, π]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


def _joint_angle(s, c):
    """Return the angle (−π, π] with sine ``s`` and cosine ``c`` (floats)."""
    angle = math.atan2(s, c)
    return math.pi if angle == -math.pi else angle


@dataclass
class ForwardResult:
    """Checked forward kinematics answer; fields are meaningful only when ``ok``."""

    ok: bool
    reason: str = ''
    position: Tuple[float, float] = (math.nan, math.nan)
    passive_angles: Tuple[float, float] = (math.nan, math.nan)
    jacobian: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    singularity: str = ''
    condition_number: float = math.inf


@dataclass
class InverseResult:
    """Checked inverse kinematics answer; fields are meaningful only when ``ok``."""

    ok: bool
    reason: str = ''
    motor_angles: Tuple[float, float] = (math.nan, math.nan)
    passive_angles: Tuple[float, float] = (math.nan, math.nan)
    jacobian: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    singularity: str = ''
    condition_number: float = math.inf


class FiveBarKinematics:
    """Forward/inverse kinematics, passive angles, Jacobian and statics of one geometry."""

    def __init__(self, geometry: Optional[FiveBarGeometry] = None):
        """Use ``geometry`` (validated) or the thesis device."""
        self.geometry = geometry if geometry is not None else FiveBarGeometry()
        self.geometry.validate()
        g = self.geometry
        self._l = (float(g.l0), float(g.l1), float(g.l2), float(g.l3), float(g.l4))
        self._mode = float(g.fk_mode)
        #: the loop closure in plain floats, :func:`make_chain` of this geometry (no floor)
        self.chain = make_chain(g)

    # ------------------------------------------------------------------ array layer
    def chain_arrays(self, theta, rates=True):
        """
        Return the :data:`CHAIN_FIELDS` of motor angles ``theta`` ``(..., 2)`` as arrays (dict).

        The expressions of :func:`make_chain`, in its order, on numpy arrays, without the floor
        and the continuation: NaN where the mechanism does not assemble (from E on; A, B and d
        stay finite). ``rates`` False stops after the positions and unit vectors (``u3y``).
        """
        l0, l1, l2, l3, l4 = self._l
        theta = np.asarray(theta, dtype=float)
        t1, t2 = theta[..., 0], theta[..., 1]
        c1 = np.cos(t1)
        s1 = np.sin(t1)
        c2 = np.cos(t2)
        s2 = np.sin(t2)
        ax = l1 * c1
        ay = l1 * s1
        bx = l0 + l4 * c2
        by = l4 * s2
        wx = bx - ax
        wy = by - ay
        d2 = wx * wx + wy * wy
        d = np.sqrt(d2)
        with np.errstate(divide='ignore', invalid='ignore'):
            inv_d = 1.0 / d
            along = (l2 * l2 - l3 * l3 + d2) * 0.5 * inv_d
            sh = self._mode * np.sqrt(l2 * l2 - along * along) * inv_d  # NaN: not assembled
            ad = along * inv_d
            u2x = (ad * wx - sh * wy) * (1.0 / l2)
            u2y = (ad * wy + sh * wx) * (1.0 / l2)
        x = ax + l2 * u2x
        y = ay + l2 * u2y
        u3x = (x - bx) * (1.0 / l3)
        u3y = (y - by) * (1.0 / l3)
        out = dict(c1=c1, s1=s1, c2=c2, s2=s2, ax=ax, ay=ay, bx=bx, by=by, d=d,
                   x=x, y=y, u2x=u2x, u2y=u2y, u3x=u3x, u3y=u3y)
        if not rates:
            return out
        sin_d = u2x * u3y - u2y * u3x
        sin_a = c1 * u2y - s1 * u2x
        cos_a = c1 * u2x + s1 * u2y
        sin_b = c2 * u3y - s2 * u3x
        cos_b = c2 * u3x + s2 * u3y
        with np.errstate(divide='ignore', invalid='ignore'):
            r2 = (1.0 / l2) / sin_d
            r3 = (1.0 / l3) / sin_d
            a21 = -l1 * (c1 * u3y - s1 * u3x) * r2
            a22 = l4 * sin_b * r2
            a31 = -l1 * sin_a * r3
            a32 = l4 * (c2 * u2y - s2 * u2x) * r3
            l2a21 = l2 * a21
            l2a22 = l2 * a22
            out.update(sin_d=sin_d, sin_a=sin_a, cos_a=cos_a, sin_b=sin_b, cos_b=cos_b,
                       sin_d_guarded=sin_d, dpsi2_dt1=a21, dpsi2_dt2=a22, dpsi3_dt1=a31,
                       dpsi3_dt2=a32, j00=-ay - l2a21 * u2y, j01=-l2a22 * u2y,
                       j10=ax + l2a21 * u2x, j11=l2a22 * u2x)
        return out

    def elbows(self, theta):
        """Return the passive joint positions A and B, each ``(..., 2)`` (m)."""
        c = self.chain_arrays(theta, rates=False)
        return np.stack((c['ax'], c['ay']), axis=-1), np.stack((c['bx'], c['by']), axis=-1)

    def forward(self, theta):
        """Return the end-effector position ``(..., 2)`` (m); NaN where it does not exist."""
        c = self.chain_arrays(theta, rates=False)
        return np.stack((c['x'], c['y']), axis=-1)

    def inverse(self, point):
        """
        Return the motor angles ``(..., 2)`` (rad) for end-effector ``point`` (m).

        Law of cosines on triangles OEA and CEB, in the branch the geometry selects. NaN where a
        chain cannot reach; joint limits are not applied here (see :meth:`solve_inverse`).
        """
        l0, l1, l2, l3, l4 = self._l
        p = np.asarray(point, dtype=float)
        x, y = p[..., 0], p[..., 1]
        r1 = np.hypot(x, y)
        r2 = np.hypot(x - l0, y)
        with np.errstate(divide='ignore', invalid='ignore'):
            c1 = (l1 * l1 - l2 * l2 + r1 * r1) / (2.0 * l1 * r1)
            c2 = (l4 * l4 - l3 * l3 + r2 * r2) / (2.0 * l4 * r2)
        ok1 = np.abs(c1) <= 1.0
        ok2 = np.abs(c2) <= 1.0
        beta1 = np.where(ok1, np.arccos(np.clip(c1, -1.0, 1.0)), np.nan)
        beta2 = np.where(ok2, np.arccos(np.clip(c2, -1.0, 1.0)), np.nan)
        t1 = np.arctan2(y, x) + self.geometry.elbow1 * beta1
        t2 = np.arctan2(y, x - l0) + self.geometry.elbow2 * beta2
        return np.stack((t1, t2), axis=-1)

    def passive_angles(self, theta):
        """
        Return the thesis' passive angles [θ3, θ4] ``(..., 2)`` (rad), wrapped to (−π, π].

        θ3 is the joint angle at B (link 4 to link 3), θ4 the one at A (link 1 to link 2).
        """
        c = self.chain_arrays(theta)
        th3 = np.arctan2(c['sin_b'], c['cos_b'])
        th4 = np.arctan2(c['sin_a'], c['cos_a'])
        return np.stack((np.where(th3 == -np.pi, np.pi, th3),
                         np.where(th4 == -np.pi, np.pi, th4)), axis=-1)

    def distal_angles(self, theta):
        """Return the absolute angles [ψ2, ψ3] of the distal links 2 and 3 (rad)."""
        c = self.chain_arrays(theta, rates=False)
        return np.stack((np.arctan2(c['u2y'], c['u2x']), np.arctan2(c['u3y'], c['u3x'])),
                        axis=-1)

    def jacobian(self, theta):
        """Return the analytic Jacobian d(x, y)/d(θ1, θ2), shape ``(..., 2, 2)`` (m/rad)."""
        c = self.chain_arrays(theta)
        jac = np.empty(np.shape(c['x']) + (2, 2))
        jac[..., 0, 0] = c['j00']
        jac[..., 0, 1] = c['j01']
        jac[..., 1, 0] = c['j10']
        jac[..., 1, 1] = c['j11']
        return jac

    def jacobian_fd(self, theta, eps=1e-7):
        """Return the Jacobian by central finite differences of :meth:`forward`."""
        theta = np.asarray(theta, dtype=float)
        cols = []
        for j in range(2):
            step = np.zeros(2)
            step[j] = eps
            cols.append((self.forward(theta + step) - self.forward(theta - step)) / (2.0 * eps))
        return np.stack(cols, axis=-1)

    def cartesian_velocity(self, theta, theta_dot):
        """Return the end-effector velocity ``J·θ̇`` (m/s)."""
        jac = self.jacobian(theta)
        return np.einsum('...ij,...j->...i', jac, np.asarray(theta_dot, dtype=float))

    def joint_torque(self, theta, force):
        """Return the static joint torques ``τ = Jᵀ F`` (N·m) for an end-effector force (N)."""
        jac = self.jacobian(theta)
        return np.einsum('...ji,...j->...i', jac, np.asarray(force, dtype=float))

    def singularity_measures(self, theta):
        """
        Return (left chain, right chain, distal) sines, ``(..., 3)``; 0 means singular.

        Left/right: |sin| of the angle between proximal and distal link of each chain (0 when
        stretched or folded). Distal: |sin| of the angle between the two distal links.
        """
        c = self.chain_arrays(theta)
        return np.abs(np.stack((c['sin_a'], c['sin_b'], c['sin_d']), axis=-1))

    def within_limits(self, theta):
        """Return True where both motor angles are inside the joint limits."""
        theta = np.asarray(theta, dtype=float)
        (lo1, hi1), (lo2, hi2) = self.geometry.joint_limits
        return ((theta[..., 0] >= lo1) & (theta[..., 0] <= hi1)
                & (theta[..., 1] >= lo2) & (theta[..., 1] <= hi2))

    # ------------------------------------------------------------------ scalar fast path
    def point(self, t1, t2):
        """
        Evaluate one configuration with plain floats: (x, y, J, measures, ψ2, ψ3), or None.

        The values of :attr:`chain` (:func:`make_chain`), for control loops that need one θ at
        a time. ``J`` is the tuple (j00, j01, j10, j11) of d(x, y)/d(θ1, θ2) (m/rad), or None
        where the distal links are exactly collinear; ``measures`` is (left, right, distal)
        |sin| as in :meth:`singularity_measures`. None where the mechanism does not assemble.
        """
        c = self.chain(t1, t2)
        if c is None:
            return None
        (_, _, _, _, _, _, _, _, _, x, y, u2x, u2y, u3x, u3y, sin_d, sin_a, _, sin_b, _,
         _, _, _, _, _, j00, j01, j10, j11) = c
        measures = (abs(sin_a), abs(sin_b), abs(sin_d))
        jac = None if sin_d == 0.0 else (j00, j01, j10, j11)
        return x, y, jac, measures, math.atan2(u2y, u2x), math.atan2(u3y, u3x)

    # ------------------------------------------------------------------ checked layer
    def singularity(self, theta):
        """Name the near-singularity at ``theta`` (one configuration) or return ''."""
        theta = np.asarray(theta, dtype=float)
        c = self.chain(float(theta[0]), float(theta[1]))
        return '' if c is None else self._singularity_kind(*c[_ANGLES])

    def _singularity_kind(self, sin_d, sin_a, cos_a, sin_b, cos_b):
        thr = self.geometry.singularity_threshold
        kinds = []
        for chain, s, c in (('left', sin_a, cos_a), ('right', sin_b, cos_b)):
            if abs(s) < thr:
                kinds.append(f'{chain} chain {"stretched" if c > 0 else "folded"}')
        if abs(sin_d) < thr:
            kinds.append('distal links collinear')
        return ', '.join(kinds)

    @staticmethod
    def condition_number(jac):
        """
        Return the 2-norm condition number σmax/σmin of one 2×2 Jacobian (inf when singular).

        Closed form: with T = Σ j_ik² and D = |det J|, σmax² = (T + √(T² − 4D²))/2 and
        σmax/σmin = σmax²/D.
        """
        a, b, c, d = (float(v) for v in np.asarray(jac, dtype=float).reshape(4))
        if not all(math.isfinite(v) for v in (a, b, c, d)):
            return math.inf
        total = a * a + b * b + c * c + d * d
        det = abs(a * d - b * c)
        if det <= 1e-15 * total:
            return math.inf
        smax2 = 0.5 * (total + math.sqrt(max(total * total - 4.0 * det * det, 0.0)))
        return smax2 / det

    def _describe(self, t1, t2):
        """Return (position, passive angles, J, singularity, condition) of one θ, or None."""
        c = self.chain(t1, t2)
        if c is None:
            return None
        (_, _, _, _, _, _, _, _, _, x, y, _, _, _, _, sin_d, sin_a, cos_a, sin_b, cos_b,
         _, _, _, _, _, j00, j01, j10, j11) = c
        if sin_d == 0.0:
            return None
        jac = (j00, j01, j10, j11)
        passive = (_joint_angle(sin_b, cos_b), _joint_angle(sin_a, cos_a))
        return ((x, y), passive, np.array(jac).reshape(2, 2),
                self._singularity_kind(sin_d, sin_a, cos_a, sin_b, cos_b),
                self.condition_number(jac))

    def solve_forward(self, theta) -> ForwardResult:
        """Solve forward kinematics of one configuration, checked; never raises on bad input."""
        try:
            theta = np.asarray(theta, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return ForwardResult(False, 'motor angles must be two numbers')
        if theta.shape != (2,):
            return ForwardResult(False, f'expected 2 motor angles, got {theta.size}')
        if not np.all(np.isfinite(theta)):
            return ForwardResult(False, 'motor angles must be finite (got NaN or inf)')
        t1, t2 = float(theta[0]), float(theta[1])
        described = self._describe(t1, t2)
        if described is None:
            d = float(self.chain_arrays(theta, rates=False)['d'])
            _, _, l2, l3, _ = self._l
            why = ('the distal links cannot meet (elbows too close)' if d <= abs(l2 - l3)
                   else 'the distal links cannot reach each other')
            return ForwardResult(False, f'{why}: |AB| = {d:.4f} m, distal links {l2} m and '
                                        f'{l3} m')
        if not bool(self.within_limits(theta)):
            return ForwardResult(False, self._limit_reason(theta))
        position, passive, jac, kind, cond = described
        return ForwardResult(True, '', position, passive, jac, kind, cond)

    def _limit_reason(self, theta):
        (lo1, hi1), (lo2, hi2) = self.geometry.joint_limits
        for name, value, lo, hi in (('theta1', theta[0], lo1, hi1),
                                    ('theta2', theta[1], lo2, hi2)):
            if not lo <= value <= hi:
                return (f'{name} = {math.degrees(value):.2f} deg is outside its joint limits '
                        f'[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg')
        return ''

    def solve_inverse(self, point) -> InverseResult:
        """
        Solve inverse kinematics of one point (m), checked; never raises on bad input.

        Reasons for failure: non-finite input, on or below the base line (the device works in
        y > 0), out of reach of a chain (outside the annulus |l1 − l2| ≤ |OE| ≤ l1 + l2, or the
        same for C), past a joint limit, or an assembly that is not the configured one. The
        motor angles are the representatives (modulo 2π) inside the joint-limit ranges.
        """
        try:
            p = np.asarray(point, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return InverseResult(False, 'target must be two numbers (x, y)')
        if p.shape != (2,):
            return InverseResult(False, f'expected a 2-D target (x, y), got {p.size} values')
        if not np.all(np.isfinite(p)):
            return InverseResult(False, 'target must be finite (got NaN or inf)')
        x, y = float(p[0]), float(p[1])
        code, t1, t2, _ = self.inverse_angles(x, y)
        if code:
            return InverseResult(False, self._inverse_reason(code, x, y, t1, t2))
        _, passive, jac, kind, cond = self._describe(t1, t2)
        return InverseResult(True, '', (t1, t2), passive, jac, kind, cond)

    def inverse_angles(self, x, y):
        """
        Return ``(code, θ1, θ2, chain)``: the inverse kinematics of one finite point in floats.

        The one home of the inverse closed forms (``solve_inverse`` adds the input checks and
        the reasons; the controller's minimum-jerk path calls this every cycle). ``code`` is
        '' when solved (``chain``: the :func:`make_chain` tuple at the solution), else one of
        'below' (on or below the base line), 'far1'/'near1' (outside the annulus of the left
        chain, from O), 'far2'/'near2' (the right chain, from C), 'limit' (past a joint limit;
        θ1, θ2 are the representatives found) or 'assembly' (reachable only with the distal
        links crossed the other way). The motor angles are the representatives (modulo 2π)
        at or above each joint's lower limit.
        """
        l0, l1, l2, l3, l4 = self._l
        if y <= 0.0:
            return 'below', math.nan, math.nan, None
        r1, r2 = math.hypot(x, y), math.hypot(x - l0, y)
        if r1 > l1 + l2:
            return 'far1', math.nan, math.nan, None
        if r1 < abs(l1 - l2):
            return 'near1', math.nan, math.nan, None
        if r2 > l4 + l3:
            return 'far2', math.nan, math.nan, None
        if r2 < abs(l4 - l3):
            return 'near2', math.nan, math.nan, None
        beta1 = math.acos(max(-1.0, min(1.0, (l1 * l1 - l2 * l2 + r1 * r1) / (2 * l1 * r1))))
        beta2 = math.acos(max(-1.0, min(1.0, (l4 * l4 - l3 * l3 + r2 * r2) / (2 * l4 * r2))))
        g = self.geometry
        two_pi = 2.0 * math.pi
        t1 = g.theta1_min + (math.atan2(y, x) + g.elbow1 * beta1 - g.theta1_min) % two_pi
        t2 = g.theta2_min + (math.atan2(y, x - l0) + g.elbow2 * beta2 - g.theta2_min) % two_pi
        if not (t1 <= g.theta1_max and t2 <= g.theta2_max):
            return 'limit', t1, t2, None
        # The configured FK assembly must give the same point back (otherwise the point is only
        # reachable with the distal links crossed over the other way).
        c = self.chain(t1, t2)
        if c is None or c[_CHAIN_SIN_D] == 0.0 \
                or math.hypot(c[_CHAIN_X] - x, c[_CHAIN_Y] - y) > 1e-9:
            return 'assembly', t1, t2, None
        return '', t1, t2, c

    def _inverse_reason(self, code, x, y, t1, t2):
        l0, l1, l2, l3, l4 = self._l
        if code == 'below':
            return f'target y = {y:.4f} m is on or below the base line; the workspace is y > 0'
        if code in ('far1', 'near1', 'far2', 'near2'):
            left = code.endswith('1')
            name = 'left chain (from O)' if left else 'right chain (from C)'
            r = math.hypot(x, y) if left else math.hypot(x - l0, y)
            la, lb = (l1, l2) if left else (l4, l3)
            if code.startswith('far'):
                return (f'target is out of reach of the {name}: distance {r:.4f} m > '
                        f'{la + lb:.4f} m')
            return (f'target is too close for the {name}: distance {r:.4f} m < '
                    f'{abs(la - lb):.4f} m')
        if code == 'limit':
            return self._limit_reason(_wrap(np.array((t1, t2))))
        return 'target is reachable only in the other assembly mode (distal links crossed)'
