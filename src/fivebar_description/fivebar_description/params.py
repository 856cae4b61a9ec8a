"""
Parameter spec of linkage_node (no rclpy).

The node declares :data:`NODE_SPEC`: the geometry (``GEOMETRY_SPEC`` of
:mod:`fivebar_kinematics.params`, read-only, from the shared rig file) and
:data:`LINKAGE_NODE_SPEC`, its own parameters (``config/linkage_node.yaml`` is generated from
it; a test checks it).
"""

import re

from fivebar_kinematics.params import GEOMETRY_SPEC
from fivebar_parameters.spec import Param, Spec

_NODE_NAME = re.compile(r'/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*\Z')


def _node_name(value):
    if not _NODE_NAME.match(value):
        raise ValueError('must be a node name, relative (resolved in this node\'s namespace) '
                         f'or absolute, e.g. pid_controller_node or /rig1/pid_controller_node; '
                         f'got {value!r}')


#: linkage_node's own parameters.
LINKAGE_NODE_SPEC = Spec((
    Param('controller_node', 'pid_controller_node', 'node whose haptic scene (wall.*, '
          "spring.*) is drawn; a relative name is resolved in this node's namespace",
          validator=_node_name),
    Param('marker_rate_hz', 10.0, 'rate of the marker updates (the workspace and the scene '
          'are sent again every second)', unit='Hz', min=0.5, max=60.0),
    Param('trail_length', 400, 'points kept in the end-effector trail', min=2, max=5000),
    Param('trail_min_step', 0.0005, 'a trail point is added once the end effector moved this '
          'far from the last one', unit='m', min=0.0, max=0.05),
    Param('force_scale', 0.05, 'length of the rendered-force arrow per newton', unit='m/N',
          min=0.001, max=1.0),
    Param('workspace_resolution', 0.001, 'grid step of the workspace outline (its points are '
          'refined onto the boundary)', unit='m', min=0.0002, max=0.01, read_only=True),
))

#: Everything linkage_node declares.
NODE_SPEC = GEOMETRY_SPEC + LINKAGE_NODE_SPEC

LINKAGE_YAML_HEADER = """\
Parameters of fivebar_description's linkage_node (generated from
fivebar_description.params.LINKAGE_NODE_SPEC; a test checks it). The geometry is not here:
it comes from the shared rig file (fivebar_kinematics/config/rig.yaml, loaded first):
  linkage_node --ros-args --params-file <rig.yaml> --params-file <this file>"""
