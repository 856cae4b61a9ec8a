"""
Time-domain passivity of the haptic scene: observer and variable-damping controller (no ROS).

Hannaford and Ryu (2002) make a sampled virtual environment passive at run time instead of
bounding its stiffness beforehand: a *passivity observer* (PO) sums the energy that flows into
the environment at the device port, and when that sum goes negative (the environment has
given out more than it took: the sampling, the delay and the velocity filter made a
conservative spring an energy source), a *passivity controller* (PC) adds a variable damping
α that dissipates exactly the excess. Here the port is the end-effector and the environment is
the force mode's haptic scene (walls, springs, boundary, viscous field). The commanded force
(an active source by design) and the friction/gravity feed-forward are not part of it: free
space (no scene force) is never touched, so the layer is exactly transparent there.

Sampling made explicit (Ryu, Kim and Hannaford, 2004: the position-based observer). The force
F_k computed from the sample at t_k is held (zero-order hold) over one period, starting
``delay_samples`` d periods later. Over [t_{k−1}, t_k] the device therefore felt the constant
force F_{k−1−d}, and the energy that flowed into the environment over that interval is exactly

    ΔE_k = −F_{k−1−d} · (x_k − x_{k−1})          (J; x the end-effector position, m)

whatever the motion within the interval: no velocity estimate and no rectangle rule are involved.
Exactly so at the joint port: what is held is the torque τ = Jᵀ(q_k)·F_k, and the end-effector
force varies with J over the period, so given the motor angles (the controller passes them, with
the Jacobian to :meth:`PassivityLayer.applied`) the observer counts ΔE_k = −τ_{k−1−d}·(q_k −
q_{k−1}), the actuators' work itself; the end-effector form above is its first-order estimate (on a
contact bouncing 5–7 mm deep at 200 Hz it missed ~0.6 mJ over a run, as much as the energy
criterion's tolerance). The observer is E_k = E_{k−1} + ΔE_k (J), computed from the measured
(encoder) positions, so it is exact up to the encoder's quantisation (for a constant force the sum
telescopes: the error is one count times the force, it does not accumulate; a force that changes at
every count, a PC chattering on noise, does accumulate it: hence the velocity floor below). The
force counted is the one the torques render (after the singularity fade and the torque limit,
:meth:`applied`), including the PC's own damping force: what the PC does is observed as well, so a
PC force that a delay or noise turned into a source is caught by the next cycles.

The controller, with the hold and the delay made explicit as well. The force F_k computed now
is held over [t_{k+d}, t_{k+d+1}], after the d forces already computed. The PC predicts what
they all will draw from the environment, from the velocity extrapolated to each of those
periods (v the backward difference of the measured positions, Δv its change over the last
period: the velocity over [t_{k+j}, t_{k+j+1}] is v + (j + 1)·Δv), and when the observed energy
would not cover it,

    excess = T·(Σ_pending F_j·v_j + F_k·w) − E_k > 0,   w = v + (d + 1)·Δv,

it sends F_k − α·w with the damping that dissipates exactly the excess over that period,

    α = excess / (T·|w|²),  clipped to [0, max(F_k·w, 0)/|w|² + α_max]      (N·s/m):

at most it cancels the part of F_k along the motion (the spring's release, which a reduction
cannot destabilise) plus a bounded damper α_max. Both the extrapolation and the cancellation
need confirmed motion: the device moved by more than one count in the previous period as
well. From rest, one count
step in a period is not a velocity (the true motion may be a fraction of a count over many
periods), and Δv from it would triple it: the PC then kicked the device with
α·w ~ the whole spring force for one period at each count step, an energy source below the
observer's resolution (found in a contact ringing down to rest with a deficit left: the
actuators put out ~0.3 mJ/s while the observer, seeing whole counts, saw a tenth of it); at
the first step only the bounded damper α_max acts. Prediction errors are not lost: the force
actually held, PC included, is what the observer counts next, so a deficit left over is
dissipated by the following cycles (and the PC keeps acting, also just outside a wall, until
E ≥ 0 again). Hannaford and Ryu's original PC is the case d = 0 without the extrapolation,
reacting to E_k < 0 after the fact; with a period of delay that reaction comes two periods
late, which at 200 Hz is most of a hard contact.

Bounds (:func:`damping_bound`, :func:`stiffness_cap`, ``haptic_setup.DevicePassivity``):

* α_max from the device's own mass: a damper computed from a sampled velocity and applied d
  periods later is itself a sampled loop; on a mass m it stays stable and dissipative while
  α·T·(1 + 2d)/m < 1, so α_max ≤ m_min/(T·(1 + 2d)), m_min the smallest eigenvalue of the
  end-effector mass matrix over the workspace (0.016 kg; a hand only adds mass);
* the velocity noise: the PC acts only while the device moves by more than
  ``velocity_floor`` (one encoder count per period, m/s): a single count of jitter is not
  motion, and α = excess/(T·|w|²) would turn it into a buzz (the deficit is carried over
  until the device moves);
* the torque limit: the force law scales the whole force to fit it (direction kept); what was
  scaled away is what the observer then counts.

Cost: plain float arithmetic on preallocated attributes; no list, array or object is created
in :meth:`PassivityLayer.force` or :meth:`PassivityLayer.applied` (the in-loop law's 1 kHz
budget). Diagnostics: :attr:`PassivityLayer.energy` (J, the observer), :attr:`damping` (N·s/m,
this cycle's α), :attr:`activations` (cycles with α > 0 so far) and
:attr:`activations_per_second` (over the last whole second of sample time).

References: B. Hannaford and J.-H. Ryu, "Time-domain passivity control of haptic interfaces",
IEEE Trans. Robotics and Automation 18(1), 2002; J.-H. Ryu, Y. S. Kim and B. Hannaford,
"Sampled- and continuous-time passivity and stability of virtual environments", IEEE Trans.
Robotics 20(4), 2004; J. E. Colgate and G. G. Schenkel, "Passivity of a class of sampled-data
systems: application to haptic interfaces", J. Robotic Systems 14(1), 1997.
"""

import math

__all__ = ['damping_bound', 'MAX_DELAY', 'PassivityLayer', 'stiffness_cap']

#: Largest delay (periods) the observer keeps forces for.
MAX_DELAY = 10
_isfinite = math.isfinite


def damping_bound(mass, rate_hz, delay_samples=0):
    """
    Return the largest PC damping (N·s/m) a sampled damper keeps dissipative on ``mass`` (kg).

    α·T·(1 + 2d)/m < 1, T = 1/``rate_hz``, d = ``delay_samples``: a backward-difference damper
    held over one period (d = 0) on a free mass is stable for α·T/m < 2 and dissipative with
    margin below 1; each period of delay costs about a factor three (Colgate's delay factor).
    ValueError for a non-positive mass or rate, or a negative delay.
    """
    m = float(mass)
    rate = float(rate_hz)
    d = int(delay_samples)
    if not (_isfinite(m) and m > 0.0 and _isfinite(rate) and rate > 0.0) or d < 0:
        raise ValueError(f'mass and rate_hz must be positive and delay_samples >= 0, got '
                         f'{mass!r}, {rate_hz!r}, {delay_samples!r}')
    return m * rate / (1.0 + 2.0 * d)


def stiffness_cap(force_limit, count_displacement, counts=10):
    """
    Return the stiffest wall (N/m) the device can render with ``counts`` encoder counts.

    ``force_limit`` (N): the smallest end-effector force the torque limit allows (the wall
    saturates there); ``count_displacement`` (m): the largest end-effector displacement of one
    encoder count. Above F_lim/(counts·δx) the whole force range of the wall is crossed in fewer
    than ``counts`` counts: the rendered force is a staircase of steps larger than F_lim/counts
    and the velocity noise times any damping the PC may add becomes a buzz; the wall is then
    a position-quantised switch, not a spring.
    """
    f = float(force_limit)
    dx = float(count_displacement)
    n = float(counts)
    if not (_isfinite(f) and f > 0.0 and _isfinite(dx) and dx > 0.0 and n > 0.0):
        raise ValueError(f'force_limit, count_displacement and counts must be positive, got '
                         f'{force_limit!r}, {count_displacement!r}, {counts!r}')
    return f / (n * dx)


class PassivityLayer:
    """
    Passivity observer and variable-damping controller at the end-effector port.

    ``rate_hz``: the loop rate (T = 1/rate_hz, the period the PC dissipates over);
    ``delay_samples`` d (0..:data:`MAX_DELAY`): periods between a sample and the period its
    force is held over (0 in the loop process, 1 across processes); ``max_damping`` α_max
    (N·s/m, > 0); ``velocity_floor`` (m/s, >= 0): no PC below this speed; ``enabled``: False
    leaves the force untouched (the observer still runs, so its energy is reported).
    Per cycle, on plain floats: ``fx, fy = layer.force(t, x, y, vx, vy, fx, fy)`` with the
    scene's force, then ``layer.applied(scale)`` with the force law's scale once the force is
    rendered (1 when nothing was scaled). See the module docstring.
    """

    __slots__ = ('enabled', 'rate_hz', 'period', 'delay_samples', 'max_damping',
                 'velocity_floor', 'energy', 'damping', 'activations',
                 'activations_per_second', '_fx', '_fy', '_head', '_px', '_py', '_have',
                 '_out_x', '_out_y', '_window_t0', '_window_count', 'difference_velocity',
                 '_t_last', '_dt_last', '_vx', '_vy', '_have_v', '_tq1', '_tq2', '_pq1', '_pq2')

    def __init__(self, rate_hz=1000.0, delay_samples=0, max_damping=10.0, velocity_floor=0.0,
                 enabled=True, difference_velocity=True):
        """Check and store the settings (ValueError with the reason); start with E = 0."""
        self.difference_velocity = bool(difference_velocity)
        self._fx = [0.0] * (MAX_DELAY + 1)  # forces held, newest at _head (ring, in place)
        self._fy = [0.0] * (MAX_DELAY + 1)
        self._tq1 = [0.0] * (MAX_DELAY + 1)  # the same forces as joint torques (N·m)
        self._tq2 = [0.0] * (MAX_DELAY + 1)
        self.configure(rate_hz, delay_samples, max_damping, velocity_floor, enabled)
        self.reset()

    def configure(self, rate_hz, delay_samples, max_damping, velocity_floor=None,
                  enabled=None):
        """Change the settings (checked first: ValueError, nothing changed); E is kept."""
        rate = float(rate_hz)
        d = int(delay_samples)
        alpha = float(max_damping)
        floor = self.velocity_floor if velocity_floor is None else float(velocity_floor)
        if not (_isfinite(rate) and rate > 0.0):
            raise ValueError(f'rate_hz must be positive and finite, got {rate_hz!r}')
        if not 0 <= d <= MAX_DELAY:
            raise ValueError(f'delay_samples must be in 0..{MAX_DELAY}, got {delay_samples!r}')
        if not (_isfinite(alpha) and alpha >= 0.0):
            raise ValueError(f'max_damping must be finite and >= 0, got {max_damping!r}')
        if not (_isfinite(floor) and floor >= 0.0):
            raise ValueError(f'velocity_floor must be finite and >= 0, got {velocity_floor!r}')
        self.rate_hz = rate
        self.period = 1.0 / rate
        self.delay_samples = d
        self.max_damping = alpha
        self.velocity_floor = floor
        if enabled is not None:
            self.enabled = bool(enabled)

    def reset(self):
        """Forget the history: E = 0, no force held, no previous position, counters zero."""
        fx, fy, t1, t2 = self._fx, self._fy, self._tq1, self._tq2
        for i in range(len(fx)):
            fx[i] = fy[i] = t1[i] = t2[i] = 0.0
        self._pq1 = self._pq2 = math.nan
        self._head = 0
        self._px = self._py = 0.0
        self._have = False
        self._t_last = self._dt_last = 0.0
        self._vx = self._vy = 0.0
        self._have_v = False
        self._out_x = self._out_y = 0.0
        self.energy = 0.0
        self.damping = 0.0
        self.activations = 0
        self.activations_per_second = 0.0
        self._window_t0 = math.nan
        self._window_count = 0

    def forget_position(self):
        """Drop the previous sample (a gap, a bad sample): the next cycle observes no motion."""
        self._have = False
        self._have_v = False

    def force(self, t, x, y, vx, vy, fx, fy, q1=None, q2=None):
        """
        Observe the last period and return the scene force ``(fx, fy)`` (N) with the PC's.

        ``t`` (s) the sample time, ``x, y`` (m) the measured end-effector position, ``vx, vy``
        (m/s) its measured velocity, ``fx, fy`` (N) the scene's force for this sample (all
        finite floats). Call :meth:`applied` once the force law has scaled the total force.
        With the motor angles ``q1, q2`` (rad) the observer counts the energy at the joint
        port, −τ_{k−1−d}·(q_k − q_{k−1}) with the torques :meth:`applied` recorded (exact for
        held torques: the hold is in torque, the end-effector force varies with J over the
        period); without, at the end-effector port (first order in the motion per period).
        """
        fxs, fys = self._fx, self._fy
        n = MAX_DELAY + 1
        px, py = self._px, self._py
        have = self._have
        if have:
            # the force held over the last period: computed d + 1 samples ago
            i = self._head - self.delay_samples
            if i < 0:
                i += n
            p1 = self._pq1
            if q1 is not None and p1 == p1:  # joint port (p1 NaN: no previous angles)
                self.energy -= self._tq1[i] * (q1 - p1) + self._tq2[i] * (q2 - self._pq2)
            else:
                self.energy -= fxs[i] * (x - px) + fys[i] * (y - py)
            self._dt_last = t - self._t_last
        self._px = x
        self._py = y
        if q1 is not None:
            self._pq1 = q1
            self._pq2 = q2
        self._t_last = t
        self._have = True
        alpha = 0.0
        if self.enabled:
            d = self.delay_samples
            ax = ay = 0.0  # velocity change per period (extrapolation)
            floor = self.velocity_floor
            confirmed = False  # moving by more than one count in the previous period too
            if self.difference_velocity and have and self._dt_ok():
                vx = (x - px) / self._dt_last
                vy = (y - py) / self._dt_last
                if self._have_v:
                    ux, uy = self._vx, self._vy
                    if ux * ux + uy * uy > floor * floor:
                        confirmed = True
                        ax = vx - ux
                        ay = vy - uy
                self._vx, self._vy, self._have_v = vx, vy, True
            else:
                self._have_v = False
                confirmed = True  # a measured velocity: no count steps to confirm
            moving = vx * vx + vy * vy > floor * floor  # more than one count a period
            period = self.period
            # the forces already computed but not yet held: predicted draw over their periods
            pending = 0.0
            i = self._head
            for j in range(d, 0, -1):  # held over [k + d - j, k + d - j + 1]
                c = d - j + 1
                pending += fxs[i] * (vx + c * ax) + fys[i] * (vy + c * ay)
                i = i - 1 if i > 0 else n - 1
            # this force is held over [k + d, k + d + 1]: the velocity predicted there
            wx = vx + (d + 1) * ax
            wy = vy + (d + 1) * ay
            w2 = wx * wx + wy * wy
            if moving and w2 > 0.0:
                draw = fx * wx + fy * wy  # power this force would draw from the scene
                excess = period * (pending + draw) - self.energy
                if excess > 0.0:
                    alpha = excess / (period * w2)
                    # cancel at most what this force draws, plus a bounded damper
                    top = self.max_damping
                    if draw > 0.0 and confirmed:
                        top += draw / w2
                    alpha = top if alpha > top else alpha
                    vx, vy = wx, wy
        self.damping = alpha
        if alpha > 0.0:
            fx = fx - alpha * vx
            fy = fy - alpha * vy
            self.activations += 1
            self._window_count += 1
        t0 = self._window_t0
        if not t0 <= t:  # first cycle (NaN) or the clock went back: a fresh window
            self._window_t0 = t
            self._window_count = 0
        elif t - t0 >= 1.0:
            self.activations_per_second = self._window_count / (t - t0)
            self._window_t0 = t
            self._window_count = 0
        self._out_x = fx
        self._out_y = fy
        return fx, fy

    def _dt_ok(self):
        """Return True when the last step is a usable period (0.5 T .. 2 T)."""
        dt = self._dt_last
        period = self.period
        return 0.5 * period <= dt <= 2.0 * period

    def applied(self, scale=1.0, jacobian=None):
        """
        Record the force the torques render this period: ``scale`` × the force returned.

        ``scale``: the force law's factor (singularity fade × torque limit; 0 when nothing was
        rendered). The newest entry of the held-force ring; with the ``jacobian``
        (j00, j01, j10, j11) the torques Jᵀ·F too (the joint-port observer).
        """
        head = self._head + 1
        if head > MAX_DELAY:
            head = 0
        self._head = head
        fx = scale * self._out_x
        fy = scale * self._out_y
        self._fx[head] = fx
        self._fy[head] = fy
        if jacobian is None:
            self._tq1[head] = self._tq2[head] = 0.0
        else:
            j00, j01, j10, j11 = jacobian
            self._tq1[head] = j00 * fx + j10 * fy
            self._tq2[head] = j01 * fx + j11 * fy

    def not_applied(self):
        """Record that no scene force is rendered this period (zero torque, a bad sample)."""
        self._out_x = self._out_y = 0.0
        self.applied(0.0)
