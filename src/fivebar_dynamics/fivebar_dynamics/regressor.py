"""
The five-bar's inverse dynamics as a regressor, linear in its base parameters (no ROS).

The rigid-body model of :mod:`fivebar_dynamics.plant` (M(q) q̈ + C(q, q̇) q̇ + g(q) plus viscous
and Coulomb friction per motor) depends on the physical parameters only through a few groups.
With the plant's notation (S_i = m_i c_i, K_i = I_i + m_i c_i², link 2 carrying the
end-effector mass m_e at distance l2 from A, Jr the rotor inertias) the mass matrix is

    M11 = K1' + 2 S2' l1 cos(ψ2 − θ1) a21 + K2' a21² + K3 a31²
    M12 = S2' l1 cos(ψ2 − θ1) a22 + K2' a21 a22 + S3 l4 cos(ψ3 − θ2) a31 + K3 a31 a32
    M22 = K4' + 2 S3 l4 cos(ψ3 − θ2) a32 + K3 a32² + K2' a22²

(a_ij = ∂ψi/∂θj) and the same groups carry the Coriolis and gravity terms. The groups
(:func:`group_names`) are

    K1' = K1 + Jr1 + (m2 + m_e) l1²     K2' = K2 + m_e l2²     K3' = K3
    K4' = K4 + Jr2 + m3 l4²             S2' = S2 + m_e l2      S3' = S3
    G1  = S1 + (m2 + m_e) l1            G4  = S4 + m3 l4       (only with gravity)
    fv1, fv2 (viscous), fc1, fc2 (Coulomb)

so that τ = Y_g(q, q̇, q̈) θ_g. Each inertial column is the torque of one group: the K2' column,
for instance, is (a21, a22) ψ̈2 with ψ̈2 = a21 θ̈1 + a22 θ̈2 + ψ̈2⁰ (ψ̈2⁰ the velocity-product
acceleration of the plant's docstring). Gravity enters with the vector g·(direction) in the
plane; a flat rig (no gravity) has no G columns, and S1, S4 do not act at all.

The groups are not yet independent: a point mass at E acts the same whether it is carried by
link 2 (at l2 from A) or by link 3 (at l3 from B), so the direction
n = (K1' l1², K2' l2², K3' −l3², K4' −l4², S2' l2, S3' −l3, G1 l1, G4 −l4) leaves every
torque unchanged (Y_g n = 0; the QR below finds exactly this one). The base parameters
(:func:`base_names`) move link 3's first moment S3 onto such a point mass (θ = θ_g + (S3 / l3) n,
so that S3 drops out):

    K1 = K1' + S3 l1² / l3    K2 = K2' + S3 l2² / l3    K3 = K3 − S3 l3    K4 = K4' − S3 l4² / l3
    S2 = S2' + S3 l2 / l3     G1 = G1 + S3 l1 / l3      G4 = G4 − S3 l4 / l3

9 parameters flat (5 inertial, 4 friction), 11 standing up; τ = Y(q, q̇, q̈) θ. The base K3 may
be negative (it is not an inertia of a body).

:meth:`Regressor.standard_rows` expresses the same torque in the 15 per-body parameters (m_i, S_i,
K_i of links 1..4, Jr1, Jr2, m_e) plus friction; :func:`base_reduction` (QR with column
pivoting of a stacked regressor) finds its rank (9 flat, 11 standing up) and which of them
are independent: the numerical check that the base parameters above are all there is.

The kinematics are those of the plant: ``fivebar_kinematics.kinematics.make_chain`` with the
plant's ``min_distal_sine`` floor. Stops, guards, the hand force and the stick phase of the
friction are not part of the regressor (an identification rejects the samples where they act).
"""

import math

from fivebar_kinematics.geometry import FiveBarGeometry
from fivebar_kinematics.kinematics import make_chain
import numpy as np

#: Inertial groups, always present (kg·m² for K, kg·m for S).
GROUP_INERTIAL_NAMES = ('K1', 'K2', 'K3', 'K4', 'S2', 'S3')
#: Inertial base parameters (S3 folded into the others, see the module docstring).
INERTIAL_NAMES = ('K1', 'K2', 'K3', 'K4', 'S2')
#: Gravity base parameters (kg·m), present when the rig stands up.
GRAVITY_NAMES = ('G1', 'G4')
#: Friction base parameters: viscous (N·m·s/rad) and Coulomb (N·m) per motor.
FRICTION_NAMES = ('fv1', 'fv2', 'fc1', 'fc2')
#: Units of every base parameter.
UNITS = {'K1': 'kg·m²', 'K2': 'kg·m²', 'K3': 'kg·m²', 'K4': 'kg·m²', 'S2': 'kg·m',
         'S3': 'kg·m', 'G1': 'kg·m', 'G4': 'kg·m', 'fv1': 'N·m·s/rad', 'fv2': 'N·m·s/rad',
         'fc1': 'N·m', 'fc2': 'N·m'}
#: The per-body (standard) parameters of :func:`standard_regressor`, friction last.
STANDARD_NAMES = ('m1', 'S1', 'K1', 'm2', 'S2', 'K2', 'm3', 'S3', 'K3', 'm4', 'S4', 'K4',
                  'Jr1', 'Jr2', 'me') + FRICTION_NAMES


def gravity_vector(params):
    """Return the in-plane gravity vector (gx, gy) m/s² of ``params`` (zeros when flat)."""
    gd = params.gravity_direction
    if gd is None or params.gravity == 0.0:
        return (0.0, 0.0)
    return (params.gravity * gd[0], params.gravity * gd[1])


def group_names(gravity=True):
    """Return the group names, with the gravity groups when ``gravity`` is True."""
    return GROUP_INERTIAL_NAMES + (GRAVITY_NAMES if gravity else ()) + FRICTION_NAMES


def base_names(gravity=True):
    """Return the base-parameter names, with the gravity groups when ``gravity`` is True."""
    return INERTIAL_NAMES + (GRAVITY_NAMES if gravity else ()) + FRICTION_NAMES


def null_direction(geometry=None, gravity=True):
    """Return n over :func:`group_names`: the point mass at E moved from link 3 to link 2."""
    g = geometry if geometry is not None else FiveBarGeometry()
    values = {'K1': g.l1 ** 2, 'K2': g.l2 ** 2, 'K3': -g.l3 ** 2, 'K4': -g.l4 ** 2,
              'S2': g.l2, 'S3': -g.l3, 'G1': g.l1, 'G4': -g.l4}
    return np.array([values.get(name, 0.0) for name in group_names(gravity)])


def groups_to_base(geometry=None, gravity=True):
    """Return the matrix T with θ_base = T θ_groups (S3 folded in along the null direction)."""
    g = geometry if geometry is not None else FiveBarGeometry()
    names = group_names(gravity)
    n = null_direction(g, gravity)
    full = np.eye(len(names))
    full[:, names.index('S3')] += n / g.l3  # θ + (S3 / l3) n, S3 entry becomes 0
    keep = [i for i, name in enumerate(names) if name != 'S3']
    return full[keep]


def standard_parameters(params, geometry=None):
    """Return the standard parameters (:data:`STANDARD_NAMES`) of ``params`` as an array."""
    m = params.link_mass
    c = params.link_com
    inertia = params.link_inertia
    s = [m[i] * c[i] for i in range(4)]
    k = [inertia[i] + m[i] * c[i] * c[i] for i in range(4)]
    out = []
    for i in range(4):
        out += [m[i], s[i], k[i]]
    out += list(params.rotor_inertia) + [params.end_effector_mass]
    out += list(params.viscous_friction) + list(params.coulomb_friction)
    return np.array(out, dtype=float)


def standard_to_groups(geometry=None, gravity=True):
    """
    Return the matrix P with θ_groups = P θ_standard (rows :func:`group_names`).

    The linear map of the module docstring for the link lengths of ``geometry``.
    """
    g = geometry if geometry is not None else FiveBarGeometry()
    names = group_names(gravity)
    col = {name: i for i, name in enumerate(STANDARD_NAMES)}
    p = np.zeros((len(names), len(STANDARD_NAMES)))
    rows = {name: i for i, name in enumerate(names)}

    def put(base, std, value=1.0):
        p[rows[base], col[std]] += value

    put('K1', 'K1')
    put('K1', 'Jr1')
    put('K1', 'm2', g.l1 ** 2)
    put('K1', 'me', g.l1 ** 2)
    put('K2', 'K2')
    put('K2', 'me', g.l2 ** 2)
    put('K3', 'K3')
    put('K4', 'K4')
    put('K4', 'Jr2')
    put('K4', 'm3', g.l4 ** 2)
    put('S2', 'S2')
    put('S2', 'me', g.l2)
    put('S3', 'S3')
    if gravity:
        put('G1', 'S1')
        put('G1', 'm2', g.l1)
        put('G1', 'me', g.l1)
        put('G4', 'S4')
        put('G4', 'm3', g.l4)
    for name in FRICTION_NAMES:
        put(name, name)
    return p


def standard_to_base(geometry=None, gravity=True):
    """Return the matrix with θ_base = it @ θ_standard (rows :func:`base_names`)."""
    return groups_to_base(geometry, gravity) @ standard_to_groups(geometry, gravity)


def base_parameters(params, geometry=None, gravity=None):
    """
    Return the base parameters of ``params`` as a dict name → value.

    ``gravity`` None: the gravity groups are included when ``params`` has gravity.
    """
    if gravity is None:
        gravity = gravity_vector(params) != (0.0, 0.0)
    theta = standard_to_base(geometry, gravity) @ standard_parameters(params, geometry)
    return dict(zip(base_names(gravity), (float(v) for v in theta)))


class Regressor:
    """
    Y(q, q̇, q̈) of the five-bar: τ = Y θ with θ the base parameters (:func:`base_names`).

    :meth:`group_rows` is the same torque in the groups (one column more, S3).

    ``geometry``: the device (default: the thesis rig); ``gravity``: the in-plane gravity
    vector (gx, gy) in m/s² ((0, 0): flat rig, no G columns); ``min_distal_sine``: the plant's
    floor of |sin(ψ3 − ψ2)| (the plant's default); ``coulomb_band``: |q̇| (rad/s) over which the
    Coulomb column goes from −1 to 1 linearly (0: sign(q̇)).
    """

    def __init__(self, geometry=None, gravity=(0.0, 0.0), min_distal_sine=0.02,
                 coulomb_band=0.0):
        """Build the regressor for ``geometry`` and the gravity vector ``gravity``."""
        self.geometry = geometry if geometry is not None else FiveBarGeometry()
        gx, gy = (float(v) for v in gravity)
        if not (math.isfinite(gx) and math.isfinite(gy)):
            raise ValueError(f'gravity must be finite, got {gravity!r}')
        self.gravity = (gx, gy)
        self.has_gravity = (gx, gy) != (0.0, 0.0)
        self.names = base_names(self.has_gravity)
        self.group_names = group_names(self.has_gravity)
        self._keep = [i for i, name in enumerate(self.group_names) if name != 'S3']
        self.coulomb_band = float(coulomb_band)
        self._chain = make_chain(self.geometry, min_distal_sine, continuation=True)

    @classmethod
    def for_plant(cls, params, geometry=None, coulomb_band=0.0):
        """Return the regressor matching a plant with ``params`` (PlantParams)."""
        return cls(geometry, gravity_vector(params), params.min_distal_sine, coulomb_band)

    def _sign(self, v):
        band = self.coulomb_band
        if band > 0.0:
            return max(-1.0, min(1.0, v / band))
        return 1.0 if v > 0.0 else -1.0 if v < 0.0 else 0.0

    def rows(self, q, qd, qdd):
        """Return Y (2, n) at one state: q, q̇, q̈ (rad, rad/s, rad/s²)."""
        return self.group_rows(q, qd, qdd)[:, self._keep]

    def group_rows(self, q, qd, qdd):
        """Return Y_g (2, n + 1) in the groups (:func:`group_names`) at one state."""
        g = self.geometry
        l1, l2, l3, l4 = g.l1, g.l2, g.l3, g.l4
        gx, gy = self.gravity
        q1, q2 = float(q[0]), float(q[1])
        v1, v2 = float(qd[0]), float(qd[1])
        acc1, acc2 = float(qdd[0]), float(qdd[1])
        (c1, s1, c4, s4, _, _, _, _, _, _, _, u2x, u2y, u3x, u3y, _, n1u2, u1u2,
         n4u3, u4u3, dd, a21, a22, a31, a32, *_) = self._chain(q1, q2)
        w2 = a21 * v1 + a22 * v2
        w3 = a31 * v1 + a32 * v2
        p1 = l1 * v1 * v1
        p4 = l4 * v2 * v2
        w2s = w2 * w2
        w3s = w3 * w3
        rx = p1 * c1 - p4 * c4 + l2 * w2s * u2x - l3 * w3s * u3x
        ry = p1 * s1 - p4 * s4 + l2 * w2s * u2y - l3 * w3s * u3y
        al2 = (rx * u3x + ry * u3y) / (l2 * dd)  # velocity-product ψ̈2⁰, ψ̈3⁰
        al3 = (rx * u2x + ry * u2y) / (l3 * dd)
        psi2dd = a21 * acc1 + a22 * acc2 + al2
        psi3dd = a31 * acc1 + a32 * acc2 + al3
        gn2 = u2x * gy - u2y * gx
        gn3 = u3x * gy - u3y * gx
        k2 = (a21 * psi2dd, a22 * psi2dd)
        k3 = (a31 * psi3dd, a32 * psi3dd)
        s2 = (l1 * u1u2 * (2.0 * a21 * acc1 + a22 * acc2) + p1 * n1u2 * a21
              + l1 * (al2 * u1u2 - w2s * n1u2) - gn2 * a21,
              l1 * u1u2 * a22 * acc1 + p1 * n1u2 * a22 - gn2 * a22)
        s3 = (l4 * u4u3 * a31 * acc2 + p4 * n4u3 * a31 - gn3 * a31,
              l4 * u4u3 * (2.0 * a32 * acc2 + a31 * acc1) + p4 * n4u3 * a32
              + l4 * (al3 * u4u3 - w3s * n4u3) - gn3 * a32)
        cols = [(acc1, 0.0), k2, k3, (0.0, acc2), s2, s3]
        if self.has_gravity:
            cols += [(-(c1 * gy - s1 * gx), 0.0), (0.0, -(c4 * gy - s4 * gx))]
        cols += [(v1, 0.0), (0.0, v2), (self._sign(v1), 0.0), (0.0, self._sign(v2))]
        return np.array(cols, dtype=float).T

    def stack(self, q, qd, qdd):
        """Return (N, 2, n): Y at each of N states given as (N, 2) arrays."""
        q = np.asarray(q, dtype=float).reshape(-1, 2)
        qd = np.asarray(qd, dtype=float).reshape(-1, 2)
        qdd = np.asarray(qdd, dtype=float).reshape(-1, 2)
        out = np.empty((q.shape[0], 2, len(self.names)))
        for i in range(q.shape[0]):
            out[i] = self.rows(q[i], qd[i], qdd[i])
        return out

    def torque(self, theta, q, qd, qdd):
        """Return the inverse-dynamics torque Y θ (2,) N·m at one state."""
        return self.rows(q, qd, qdd) @ np.asarray(theta, dtype=float)

    def standard_rows(self, q, qd, qdd):
        """Return the regressor (2, 19) in the standard parameters (:data:`STANDARD_NAMES`)."""
        return self.group_rows(q, qd, qdd) @ standard_to_groups(self.geometry,
                                                                self.has_gravity)


def base_reduction(y, tol=1e-8):
    """
    Return (rank, independent, combination) of a stacked regressor ``y`` (rows × columns).

    QR with column pivoting of the column-normalised ``y``: ``independent`` are the indices of
    ``rank`` independent columns (in pivot order), ``combination`` (rank × n) expresses every
    column in them (y ≈ y[:, independent] @ combination), so θ_base = combination @ θ.
    """
    from scipy.linalg import qr

    y = np.asarray(y, dtype=float)
    norms = np.linalg.norm(y, axis=0)
    scale = np.where(norms > 0.0, norms, 1.0)
    _, r, piv = qr(y / scale, mode='economic', pivoting=True)
    diag = np.abs(np.diag(r))
    rank = int(np.sum(diag > tol * diag[0])) if diag.size and diag[0] > 0 else 0
    independent = piv[:rank]
    r1 = r[:rank, :rank]
    comb_scaled = np.zeros((rank, y.shape[1]))
    comb_scaled[:, piv] = np.linalg.solve(r1, r[:rank, :])
    combination = comb_scaled * scale[None, :] / scale[independent][:, None]
    return rank, independent, combination
