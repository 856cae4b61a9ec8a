"""
Parameter spec of the plant model (:class:`~fivebar_dynamics.plant.PlantParams`).

The one declaration of every physical parameter of the simulated device: its default, unit and
physical range. ``PlantParams`` validates from it; fake_hardware_node declares it as ``plant.*``
and the controller as ``plant.*`` too (the device model of its feed-forward and passivity
check), so the same names, defaults and ranges hold everywhere. The reasoning behind the
defaults is in the fivebar_daq package README.

``gravity_direction`` [0, 0] means no gravity (the rig lies flat). ``max_external_force``
bounds the simulated hand (a person pushes a handle with tens of newtons, not 10^4 N).
"""

from fivebar_parameters.spec import Param, Spec


def _friction_check(values):
    for j in range(2):
        if values['static_friction'][j] < values['coulomb_friction'][j]:
            raise ValueError('static_friction must be >= coulomb_friction (got '
                             f'{list(values["static_friction"])} < '
                             f'{list(values["coulomb_friction"])})')


def _direction_check(values):
    gx, gy = values['gravity_direction']
    if (gx, gy) != (0.0, 0.0) and (gx * gx + gy * gy) ** 0.5 < 1e-9:
        raise ValueError('gravity_direction must be [0, 0] (no gravity) or a nonzero in-plane '
                         f'vector, got {[gx, gy]}')


def _links(name, default, description, unit, lo, hi):
    return Param(name, default, description + ' (links 1..4)', unit=unit, min=lo, max=hi,
                 length=4)


def _joints(name, default, description, unit, lo, hi):
    return Param(name, default, description + ' (theta1, theta2)', unit=unit, min=lo, max=hi,
                 length=2)


PLANT_SPEC = Spec((
    _links('link_mass', (0.012, 0.008, 0.008, 0.012), 'link masses', 'kg', 1e-4, 5.0),
    _links('link_com', (0.037, 0.060, 0.060, 0.037), 'centre of mass from the proximal joint, '
           'along the link', 'm', 0.0, 1.0),
    _links('link_inertia', (1.4e-5, 9.6e-6, 9.6e-6, 1.4e-5), 'link inertia about the centre '
           'of mass', 'kg·m²', 0.0, 0.1),
    _joints('rotor_inertia', (5.0e-6, 5.0e-6), 'rotor and hub inertia (direct drive)', 'kg·m²',
            0.0, 0.01),
    Param('end_effector_mass', 0.005, 'point mass at the end-effector (handle)', unit='kg',
          min=0.0, max=5.0),
    _joints('viscous_friction', (8.0e-4, 8.0e-4), 'viscous friction', 'N·m·s/rad', 0.0, 1.0),
    _joints('coulomb_friction', (1.5e-3, 1.5e-3), 'kinetic Coulomb friction', 'N·m', 0.0, 1.0),
    _joints('static_friction', (1.7e-3, 1.7e-3), 'breakaway friction, >= coulomb_friction',
            'N·m', 0.0, 1.0),
    Param('stick_velocity', 1.0e-3, 'Karnopp stick band', unit='rad/s', min=0.0, max=1.0),
    Param('gravity_direction', (0.0, 0.0), 'in-plane direction of gravity, [0, 0]: none (flat '
          'rig); [0, -1]: standing up', min=-1e3, max=1e3, length=2),
    Param('gravity', 9.81, 'magnitude of gravity', unit='m/s²', min=0.0, max=30.0),
    Param('stop_stiffness', 50.0, 'joint-limit stop stiffness', unit='N·m/rad', min=0.0,
          max=1e4),
    Param('stop_damping', 0.1, 'joint-limit stop damping', unit='N·m·s/rad', min=0.0, max=100.0),
    Param('stop_travel', 0.05, 'how far a joint presses into its soft stop before the rigid '
          'end stop', unit='rad', min=1e-3, max=0.5),
    Param('stop_restitution', 0.0, 'coefficient of restitution of the rigid end stops (joint '
          'limits + stop_travel, elbow distance at half the clearance and margin); 0: plastic, '
          '1: elastic', min=0.0, max=1.0),
    Param('elbow_clearance', 0.02, 'elbow distance kept above |l2 - l3| + this (soft guard; '
          'rigid stop at half of it)', unit='m', min=1e-4, max=0.1),
    Param('stretch_margin', 0.002, 'elbow distance kept below l2 + l3 - this (soft guard; rigid '
          'stop at half of it)', unit='m', min=1e-4, max=0.1),
    Param('elbow_stop_stiffness', 3000.0, 'elbow guard stiffness', unit='N/m', min=0.0,
          max=1e6),
    Param('elbow_stop_damping', 8.0, 'elbow guard damping', unit='N·s/m', min=0.0, max=1e3),
    Param('min_distal_sine', 0.02, 'floor of |sin(psi3 - psi2)| in the velocity ratios (last '
          'resort of inspection calls: the rigid elbow stops keep the plant above it)',
          min=1e-4, max=0.99),
    Param('substep_hz', 4000.0, 'fixed physics rate', unit='Hz', min=2000.0, max=100000.0),
    Param('max_external_force', 50.0, 'largest force of the simulated hand on the end effector '
          '(magnitude; the plant saturates at it, fake_hardware_node refuses a message beyond '
          'it)', unit='N', min=0.0, max=1e4),
    Param('torque_noise', 0.0, 'std of a Gaussian disturbance torque per joint and substep',
          unit='N·m', min=0.0, max=1.0),
), checks=(_friction_check, _direction_check))
