"""Rigid-body trees (planar and spatial) and URDF robots as :class:`~jaxlag.LagrangianSystem` objects.

Public API (stable)
-------------------
* ``from_urdf(source, *, parametrization="physical", gravity=None, fixed_base=True, planar=False,
  damping="file", coulomb="file", rotor_inertia="file", stiffness="file", offset="file", actuated=None,
  point_forces=None, coulomb_shape="tanh", coulomb_smoothing=0.01, rotor_model="armature", name=None)``:
  the system of a URDF file or string (fixed base), each parameter's default from the file.
* ``read_urdf(source, *, fixed_base=True, planar=False) -> Tree``: the tree of a URDF, no options applied.
* ``to_urdf(system_or_tree, params=None, template=None, *, path=None) -> str``: values (e.g. identified)
  written into a copy of a URDF; read → write → read gives an equal system.
* ``Body(name, mass, com, inertia)``, ``Joint(name, parent, child, type, xyz, rpy, axis, ...)``,
  ``Tree(bodies, joints, name)``: build a tree in code; ``Tree.system(...)`` takes the options of
  ``from_urdf`` after ``planar`` (``parametrization, gravity, actuated, point_forces, coulomb_shape,
  coulomb_smoothing, rotor_model, name``); ``Tree.frames(q)`` gives world poses;
  ``Tree.with_params(params, parametrization)`` a tree holding new values.
* ``physical_to_standard(params)``, ``standard_to_physical(params)``: map a parameter dict between the two
  inertial parametrisations.

Names
-----
* coordinates: the movable, non-mimic joints' names, depth first from the root (Pinocchio's order);
* inputs: ``tau_<joint>`` per actuated joint, then ``<force>.fx, .fy, .fz`` per point force;
* parameters, per moving link ``b`` (links fixed to the world have none), then per joint ``j``:

  ===================  =========================================================================
  physical             ``b.m, b.com_x, b.com_y, b.com_z, b.Ixx, b.Ixy, b.Ixz, b.Iyy, b.Iyz, b.Izz``
                       (inertia about the centre of mass, link axes); planar ``b.m, b.com_x, b.com_y, b.Izz``
  standard             ``b.m, b.mx, b.my, b.mz, b.Ixx, b.Ixy, b.Iyy, b.Ixz, b.Iyz, b.Izz`` (Pinocchio's
                       order; first moments ``m·c`` and inertia about the link frame origin); planar
                       ``b.m, b.mx, b.my, b.Izz``. The inverse dynamics is linear in these.
  joint extras         ``j.damping, j.coulomb, j.rotor_inertia, j.stiffness, j.offset`` (those chosen)
  ===================  =========================================================================

Gravity and the geometry (origins, axes, gear ratios, spring rest positions, the Coulomb smoothing) are
constants of the system, not parameters. The conventions (frames, roll-pitch-yaw, energies, smoothing)
are in :mod:`jaxlag.bodies.tree`, the parametrisations in :mod:`jaxlag.bodies.inertia`, the URDF rules in
:mod:`jaxlag.bodies.urdf`; ``jaxlag/bodies/README.md`` is the maintainer note.

Example
-------
>>> import jax.numpy as jnp, jaxlag
>>> from jaxlag.bodies import Body, Joint, Tree
>>> arm = Tree([Body("l1", 1.0, (0.5, 0.0), 0.02), Body("l2", 0.5, (0.4, 0.0), 0.01)],
...            [Joint("q1", "world", "l1", xyz=(0.0, 0.0), rpy=0.0),
...             Joint("q2", "l1", "l2", xyz=(1.0, 0.0), rpy=0.0, damping=0.1)],
...            name="two_link").system()
>>> arm.coordinates, arm.inputs
(('q1', 'q2'), ('tau_q1', 'tau_q2'))
>>> arm.parameter_names[-1]
'q2.damping'
>>> traj = jaxlag.simulate(arm, arm.defaults, jnp.array([0.3, 0.0]), jnp.zeros(2), jnp.linspace(0.0, 1.0, 101))
>>> bool(jnp.all(jnp.isfinite(traj.q)))
True
"""

from .inertia import PHYSICAL, PHYSICAL_PLANAR, STANDARD, STANDARD_PLANAR, physical_to_standard, standard_to_physical
from .tree import COULOMB_SHAPES, EXTRAS, JOINT_TYPES, ROTOR_MODELS, Body, Joint, Tree, rpy_to_matrix
from .urdf import from_urdf, read_urdf, to_urdf

__all__ = [
    "from_urdf",
    "read_urdf",
    "to_urdf",
    "Body",
    "Joint",
    "Tree",
    "physical_to_standard",
    "standard_to_physical",
    "rpy_to_matrix",
    "PHYSICAL",
    "STANDARD",
    "PHYSICAL_PLANAR",
    "STANDARD_PLANAR",
    "EXTRAS",
    "JOINT_TYPES",
    "COULOMB_SHAPES",
    "ROTOR_MODELS",
]
