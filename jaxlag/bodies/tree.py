"""Kinematic trees of rigid bodies (planar and spatial) and the :class:`~jaxlag.LagrangianSystem` they define.

A :class:`Tree` is a set of :class:`Body` objects (links) connected by :class:`Joint` objects into a tree
rooted at a fixed base (the world). :meth:`Tree.system` writes its kinetic and potential energies as JAX
functions of named parameters; the equations of motion then come from :mod:`jaxlag.system` by autodiff,
as for every other system.

Frames (URDF's conventions)
    Every body has a frame. A joint's frame sits in its parent body's frame at ``xyz``, turned by
    ``rpy`` = (roll, pitch, yaw) about the parent's *fixed* axes x, y, z in that order, i.e.
    ``R = Rz(yaw) Ry(pitch) Rx(roll)``. The child body's frame is the joint frame moved by the joint:
    turned by ``q`` about ``axis`` (revolute, continuous), shifted by ``q · axis`` (prismatic), or not at
    all (fixed). Axes are given in the joint frame and normalised. Planar trees live in the x–y plane:
    ``xyz = (x, y)``, ``rpy = angle`` (about z), revolute axes ``±z``, prismatic axes ``(ax, ay)``.
Energies (per moving body)
    In the body's own frame (angular velocity ω, velocity v of the frame origin, gravity g_b, first
    moment ``h = m c``, ``I_O`` the inertia about the frame origin):
    ``T = ½ m v·v + v·(ω × h) + ½ ωᵀ I_O ω = ½ m v_c·v_c + ½ ωᵀ I_C ω`` and
    ``V = −m g·p − g_b·h = −m g·r_c``. Velocities are propagated from the base outwards in body
    coordinates (no world rotation matrices are formed for T and V; closed-form rotations about the
    joint axes, with the x/y/z axis cases written out). Bodies that do not move (fixed to the base through
    fixed joints only) carry no parameters: a parameter that changes nothing would be silently ignored.
Joint extras (in joint space, ``w`` the joint velocity, ``q_j`` the joint position)
    ``<joint>.damping`` b: Rayleigh dissipation ``D = ½ b w²`` (force ``−b w``);
    ``<joint>.coulomb`` c: generalized force ``−c · s(w)``, the smoothed sign ``s(w) = tanh(w / ε)``
    (``coulomb_shape="tanh"``, default, ``|s| < 1``) or ``atan(w / ε)`` (``"atan"``, the DFKI rig's form,
    ``|s| < π/2``), ``ε = coulomb_smoothing`` (default 0.01 rad/s: slope ``c/ε`` at rest);
    ``<joint>.rotor_inertia`` I_r with the joint's constant ``gear_ratio`` N: kinetic energy
    ``½ I_r (N w)²`` (``rotor_model="armature"``, the reflected inertia ``N² I_r`` MuJoCo and Pinocchio call
    armature) or ``½ I_r (N w + ω_parent·axis)²`` (``"on_parent"``: the rotor sits on the parent body and
    turns with it, as the DFKI rig's model writes it; prismatic joints always use the armature form);
    ``<joint>.stiffness`` k: spring energy ``½ k (q_j − rest)²`` (``rest`` a constant of the joint);
    ``<joint>.offset`` o: a constant generalized force ``−o`` (a torque-sensor offset: the inverse
    dynamics gains ``+o``).
Inputs
    One generalized force ``tau_<joint>`` per actuated joint (torque for revolute, force for prismatic
    joints), and for every point force ``name`` the components ``name.fx, name.fy(, name.fz)`` of a force
    in world axes applied at a point fixed in a body (:class:`jaxlag.PointForce`, by virtual work).
Mimic joints
    ``q_j = multiplier · q_leader + offset``: not a coordinate, not actuated; their extras act through
    the multiplier.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import partial

import jax.numpy as jnp
import numpy as np

from ..system import LagrangianSystem, PointForce
from .inertia import body_fields, physical_to_standard, standard_to_physical

__all__ = ["Body", "Joint", "Tree", "rpy_to_matrix", "EXTRAS", "JOINT_TYPES", "COULOMB_SHAPES", "ROTOR_MODELS"]

#: joint types a tree takes (``continuous`` is a revolute joint without limits)
JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")
#: joint-space extras that can be parameters, in the order they are declared
EXTRAS = ("damping", "coulomb", "rotor_inertia", "stiffness", "offset")
#: smoothed sign functions of the Coulomb friction
COULOMB_SHAPES = ("tanh", "atan")
#: rotor kinetic-energy models
ROTOR_MODELS = ("armature", "on_parent")


def rpy_to_matrix(rpy) -> np.ndarray:
    """The rotation of URDF's ``rpy = (roll, pitch, yaw)``: ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``.

    Args:
        rpy: three angles [rad], about the fixed x, y, z axes in that order.

    Returns:
        A 3×3 NumPy rotation matrix (exactly the identity for zero angles).

    Raises:
        ValueError: ``rpy`` does not hold three finite numbers.

    Example:
        >>> from jaxlag.bodies import rpy_to_matrix
        >>> (rpy_to_matrix((0.0, 0.0, 1.5707963267948966)).round(12) + 0.0).tolist()
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    """
    r, p, y = _floats(rpy, 3, "rpy")
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _floats(v, n: int | None, what: str) -> tuple[float, ...]:
    if isinstance(v, (int, float, np.floating, np.integer)) and n in (1, None):
        v = (v,)
    try:
        out = tuple(float(x) for x in np.asarray(v, dtype=float).reshape(-1))
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be numbers, got {v!r}") from None
    if n is not None and len(out) != n:
        raise ValueError(f"{what} must hold {n} number(s), got {len(out)}: {v!r}")
    if not all(math.isfinite(x) for x in out):
        raise ValueError(f"{what} must be finite, got {v!r}")
    return out


def _opt_float(v, what: str) -> float | None:
    return None if v is None else _floats(v, 1, what)[0]


@dataclass(frozen=True)
class Body:
    """A rigid body (a link): mass, centre of mass and inertia about the centre of mass, in its own frame.

    Args:
        name: the body's name (URDF link name); its parameters are ``<name>.m``, ``<name>.com_x``, ...
        mass: mass [kg].
        com: centre of mass in the body frame [m]: ``(x, y, z)``, or ``(x, y)`` in a planar tree.
        inertia: inertia tensor **about the centre of mass**, in the axes of the body frame [kg m²]:
            ``(ixx, ixy, ixz, iyy, iyz, izz)`` (URDF's order), or the scalar ``izz`` in a planar tree.

    Raises:
        ValueError: a value that is not a finite number, or ``com``/``inertia`` of the wrong length.

    Example:
        >>> from jaxlag.bodies import Body
        >>> Body("arm", mass=1.5, com=(0.2, 0.0), inertia=0.01).planar
        True
    """

    name: str
    mass: float = 0.0
    com: tuple = (0.0, 0.0, 0.0)
    inertia: tuple | float = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"a body needs a non-empty name, got {self.name!r}")
        object.__setattr__(self, "mass", _floats(self.mass, 1, f"body {self.name!r}: mass")[0])
        com = _floats(self.com, None, f"body {self.name!r}: com")
        if len(com) not in (2, 3):
            raise ValueError(f"body {self.name!r}: com must be (x, y, z), or (x, y) in a planar tree; got {self.com!r}")
        inertia = _floats(self.inertia, None, f"body {self.name!r}: inertia")
        want = 1 if len(com) == 2 else 6
        if len(inertia) != want:
            raise ValueError(
                f"body {self.name!r}: inertia must be "
                + ("the scalar izz in a planar body" if want == 1 else "(ixx, ixy, ixz, iyy, iyz, izz)")
                + f", got {self.inertia!r}"
            )
        object.__setattr__(self, "com", com)
        object.__setattr__(self, "inertia", inertia)

    @property
    def planar(self) -> bool:
        """Whether this is a planar body (``com`` of length 2)."""
        return len(self.com) == 2

    def physical(self) -> dict[str, float]:
        """The body's values in the physical fields (``m, com_x, ...``, inertia about the COM), by field."""
        if self.planar:
            return {"m": self.mass, "com_x": self.com[0], "com_y": self.com[1], "Izz": self.inertia[0]}
        ixx, ixy, ixz, iyy, iyz, izz = self.inertia
        c = self.com
        return dict(
            m=self.mass, com_x=c[0], com_y=c[1], com_z=c[2], Ixx=ixx, Ixy=ixy, Ixz=ixz, Iyy=iyy, Iyz=iyz, Izz=izz
        )


@dataclass(frozen=True)
class Joint:
    """A joint between a parent body and a child body, with optional joint-space extras.

    Args:
        name: the joint's name: the coordinate's name and the prefix of its parameters (``<name>.damping``).
        parent: the parent body's name (a name that is no body's is the fixed world, e.g. URDF's ``world``).
        child: the child body's name.
        type: ``"revolute"``, ``"continuous"`` (revolute without limits), ``"prismatic"`` or ``"fixed"``.
        xyz: the joint frame's origin in the parent frame [m] (planar: ``(x, y)``).
        rpy: the joint frame's orientation in the parent frame, URDF roll-pitch-yaw [rad] (planar: one angle).
        axis: the joint axis in the joint frame (normalised; default x as in URDF). Planar: revolute
            axes are ``(0, 0, ±1)`` (default ``+z``), prismatic axes ``(ax, ay)`` (default ``(1, 0)``).
        mimic: ``(leader, multiplier, offset)``: the joint follows ``multiplier · q_leader + offset``.
        damping: viscous coefficient (a parameter ``<name>.damping`` with this default), or ``None``.
        coulomb: Coulomb friction (parameter ``<name>.coulomb``), or ``None``.
        rotor_inertia: rotor inertia (parameter ``<name>.rotor_inertia``), or ``None``.
        gear_ratio: the rotor's gear ratio N (a constant; the rotor turns at ``N·w``).
        stiffness: spring stiffness (parameter ``<name>.stiffness``), or ``None``.
        rest: the spring's rest position (a constant).
        offset: constant generalized-force offset (parameter ``<name>.offset``), or ``None``.
        limit: URDF ``(lower, upper, effort, velocity)``, kept for export; the dynamics do not use it.

    Raises:
        ValueError: an unknown type (``floating`` and ``planar`` joints are not supported), a value that is
            not a finite number, a zero axis, or extras on a fixed joint.

    Example:
        >>> from jaxlag.bodies import Joint
        >>> Joint("shoulder", "base", "arm", axis=(0, 0, 2), damping=0.1).axis
        (0.0, 0.0, 1.0)
    """

    name: str
    parent: str
    child: str
    type: str = "revolute"
    xyz: tuple = (0.0, 0.0, 0.0)
    rpy: tuple | float = (0.0, 0.0, 0.0)
    axis: tuple | None = None
    mimic: tuple | None = None
    damping: float | None = None
    coulomb: float | None = None
    rotor_inertia: float | None = None
    gear_ratio: float = 1.0
    stiffness: float | None = None
    rest: float = 0.0
    offset: float | None = None
    limit: tuple | None = None

    def __post_init__(self):
        n = self.name
        if not isinstance(n, str) or not n:
            raise ValueError(f"a joint needs a non-empty name, got {n!r}")
        if self.type not in JOINT_TYPES:
            why = (
                " (a floating base: use from_urdf(..., fixed_base=True) on a model whose root is fixed)"
                if self.type == "floating"
                else " (a planar joint: write it as two prismatic joints and a revolute one)"
                if self.type == "planar"
                else ""
            )
            raise ValueError(
                f"joint {n!r} has type {self.type!r}, which jaxlag.bodies does not support{why}; "
                f"the supported types are {list(JOINT_TYPES)}"
            )
        xyz = _floats(self.xyz, None, f"joint {n!r}: xyz")
        if len(xyz) not in (2, 3):
            raise ValueError(f"joint {n!r}: xyz must be (x, y, z), or (x, y) in a planar tree; got {self.xyz!r}")
        planar = len(xyz) == 2
        # the default (0, 0, 0) is the identity in either kind of tree: a planar joint need not spell rpy=0.0
        rpy_in = 0.0 if planar and isinstance(self.rpy, tuple) and self.rpy == (0.0, 0.0, 0.0) else self.rpy
        rpy = _floats(
            rpy_in, 1 if planar else 3, f"joint {n!r}: rpy" + (" (one angle in a planar tree)" if planar else "")
        )
        if self.axis is None:
            axis = (1.0, 0.0) if planar and self.type == "prismatic" else (0.0, 0.0, 1.0) if planar else (1.0, 0.0, 0.0)
        else:
            axis = _floats(self.axis, None, f"joint {n!r}: axis")
        if planar and self.type != "prismatic" and not (len(axis) == 3 and axis[:2] == (0.0, 0.0) and axis[2] != 0):
            raise ValueError(
                f"joint {n!r}: a planar revolute/fixed joint turns about z; its axis must be (0, 0, ±1), "
                f"got {self.axis!r}"
            )
        if planar and self.type == "prismatic" and len(axis) != 2:
            raise ValueError(f"joint {n!r}: a planar prismatic axis is (ax, ay), got {self.axis!r}")
        if not planar and len(axis) != 3:
            raise ValueError(f"joint {n!r}: axis must be (x, y, z), got {self.axis!r}")
        norm = math.sqrt(sum(a * a for a in axis))
        if norm == 0.0 and self.type != "fixed":
            raise ValueError(f"joint {n!r}: the axis is zero; give the direction the joint turns about or slides along")
        axis = tuple(a / norm for a in axis) if norm > 0 else axis
        object.__setattr__(self, "xyz", xyz)
        object.__setattr__(self, "rpy", rpy)
        object.__setattr__(self, "axis", axis)
        for k in EXTRAS:
            object.__setattr__(self, k, _opt_float(getattr(self, k), f"joint {n!r}: {k}"))
        object.__setattr__(self, "gear_ratio", _floats(self.gear_ratio, 1, f"joint {n!r}: gear_ratio")[0])
        object.__setattr__(self, "rest", _floats(self.rest, 1, f"joint {n!r}: rest")[0])
        if self.type == "fixed":
            extras = [k for k in EXTRAS if getattr(self, k) is not None]
            if extras or self.mimic is not None:
                raise ValueError(f"joint {n!r} is fixed and cannot carry {extras or ['mimic']}")
        if self.mimic is not None:
            m = tuple(self.mimic)
            if len(m) != 3 or not isinstance(m[0], str):
                raise ValueError(
                    f"joint {n!r}: mimic must be (leader joint name, multiplier, offset), got {self.mimic!r}"
                )
            object.__setattr__(self, "mimic", (m[0], *_floats(m[1:], 2, f"joint {n!r}: mimic multiplier/offset")))
        if self.limit is not None:
            object.__setattr__(self, "limit", tuple(None if v is None else float(v) for v in self.limit))

    @property
    def movable(self) -> bool:
        """Whether the joint moves (revolute, continuous or prismatic)."""
        return self.type != "fixed"

    @property
    def kind(self) -> str:
        """``"revolute"`` (also for continuous), ``"prismatic"`` or ``"fixed"``."""
        return "revolute" if self.type == "continuous" else self.type


@dataclass(frozen=True)
class Tree:
    """A kinematic tree of bodies and joints with a fixed base; :meth:`system` makes it a LagrangianSystem.

    The tree is checked when it is built: unique names, one root (the fixed base: a body that is no
    joint's child, or a parent name that is no body's, such as URDF's ``world``), every body the child of
    at most one joint (two parents are a closed loop), no cycles, mimic leaders that exist and move,
    planar and spatial parts not mixed. The coordinates are the movable joints that are not mimics, in
    depth-first order from the root (children in the order the joints are given), as Pinocchio orders them.

    Args:
        bodies: the :class:`Body` objects.
        joints: the :class:`Joint` objects.
        name: the system's name.

    Raises:
        ValueError: the checks above fail; the message names the bodies or joints concerned.

    Example:
        >>> import jax.numpy as jnp
        >>> from jaxlag.bodies import Body, Joint, Tree
        >>> tree = Tree([Body("rod", mass=1.0, com=(0.0, -0.5), inertia=0.0)],
        ...             [Joint("hinge", "world", "rod", xyz=(0.0, 0.0), rpy=0.0)], name="pendulum")
        >>> pend = tree.system(gravity=(0.0, -9.81))
        >>> pend.parameter_names
        ('rod.m', 'rod.com_x', 'rod.com_y', 'rod.Izz')
        >>> float(pend.accelerations(0.0, jnp.array([0.1]), jnp.array([0.0]), pend.defaults)[0])  # -g/l sin q
        -1.958...
    """

    bodies: Sequence[Body]
    joints: Sequence[Joint]
    name: str = "tree"
    root: str = field(init=False)
    order: tuple[int, ...] = field(init=False, repr=False)
    planar: bool = field(init=False)

    def __post_init__(self):
        bodies, joints = tuple(self.bodies), tuple(self.joints)
        for b in bodies:
            if not isinstance(b, Body):
                raise TypeError(f"Tree: bodies must be jaxlag.bodies.Body objects, got {type(b).__name__}")
        for j in joints:
            if not isinstance(j, Joint):
                raise TypeError(f"Tree: joints must be jaxlag.bodies.Joint objects, got {type(j).__name__}")
        object.__setattr__(self, "bodies", bodies)
        object.__setattr__(self, "joints", joints)
        _dupes([b.name for b in bodies], "body")
        _dupes([j.name for j in joints], "joint")
        names = {b.name for b in bodies}
        planar = {b.planar for b in bodies} | {len(j.xyz) == 2 for j in joints}
        if len(planar) > 1:
            raise ValueError(
                f"{self.name}: planar and spatial bodies/joints are mixed; give all of them 2-D or all 3-D"
            )
        object.__setattr__(self, "planar", planar == {True})
        parents: dict[str, list[str]] = {}
        for j in joints:
            if j.child not in names:
                raise ValueError(f"{self.name}: joint {j.name!r} has child {j.child!r}, which is not among the bodies")
            if j.parent == j.child:
                raise ValueError(f"{self.name}: joint {j.name!r} connects body {j.child!r} to itself")
            parents.setdefault(j.child, []).append(j.name)
        loops = {c: js for c, js in parents.items() if len(js) > 1}
        if loops:
            c, js = next(iter(loops.items()))
            raise ValueError(
                f"{self.name}: closed loop: body {c!r} is the child of joints {js}; jaxlag.bodies builds trees "
                "only (cut the loop at one joint and close it with a holonomic constraint)"
            )
        roots = [b.name for b in bodies if b.name not in parents]
        roots += sorted({j.parent for j in joints if j.parent not in names})
        if len(roots) != 1:
            raise ValueError(
                f"{self.name}: the tree needs exactly one root (the fixed base), found {roots or 'none'}"
                + ("; connect the parts with joints" if len(roots) > 1 else "; some joints form a cycle")
            )
        root = roots[0]
        children: dict[str, list[int]] = {}
        for i, j in enumerate(joints):
            children.setdefault(j.parent, []).append(i)
        order: list[int] = []
        stack = list(reversed(children.get(root, [])))
        while stack:  # depth first (pre-order), children in the order given
            i = stack.pop()
            order.append(i)
            stack.extend(reversed(children.get(joints[i].child, [])))
        reached = {joints[i].child for i in order} | {root}
        cut = sorted(names - reached)
        if cut:
            raise ValueError(f"{self.name}: closed loop: bodies {cut} are not reached from the root {root!r}")
        object.__setattr__(self, "root", root)
        object.__setattr__(self, "order", tuple(order))
        byname = {j.name: j for j in joints}
        for j in joints:
            if j.mimic is not None:
                lead = byname.get(j.mimic[0])
                if lead is None or not lead.movable or lead.mimic is not None:
                    raise ValueError(
                        f"{self.name}: joint {j.name!r} mimics {j.mimic[0]!r}, which is "
                        + ("not a joint" if lead is None else "fixed" if not lead.movable else "itself a mimic joint")
                        + "; a mimic joint follows a movable joint that is a coordinate"
                    )

    # ------------------------------------------------------------------ structure
    def joint(self, name: str) -> Joint:
        """The joint called ``name`` (``KeyError`` naming the joints if there is none)."""
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(f"{self.name}: no joint {name!r}; the joints are {[j.name for j in self.joints]}")

    def body(self, name: str) -> Body:
        """The body called ``name`` (``KeyError`` naming the bodies if there is none)."""
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(f"{self.name}: no body {name!r}; the bodies are {[b.name for b in self.bodies]}")

    @property
    def coordinates(self) -> tuple[str, ...]:
        """The generalized coordinates: movable, non-mimic joints in depth-first order."""
        return tuple(self.joints[i].name for i in self.order if self.joints[i].movable and self.joints[i].mimic is None)

    @property
    def moving_bodies(self) -> tuple[str, ...]:
        """Bodies that move (a movable joint between them and the root), in depth-first order: the ones
        with parameters."""
        moving = set()
        out = []
        for i in self.order:
            j = self.joints[i]
            if j.movable or j.parent in moving:
                moving.add(j.child)
                out.append(j.child)
        return tuple(out)

    def replace_joint(self, name: str, **changes) -> Tree:
        """A copy of the tree with the joint ``name`` changed (``dataclasses.replace`` keywords, e.g.
        ``rotor_inertia=1e-4, gear_ratio=6``)."""
        self.joint(name)
        joints = [replace(j, **changes) if j.name == name else j for j in self.joints]
        return Tree(self.bodies, joints, name=self.name)

    def replace_body(self, name: str, **changes) -> Tree:
        """A copy of the tree with the body ``name`` changed (``mass=``, ``com=``, ``inertia=``)."""
        self.body(name)
        bodies = [replace(b, **changes) if b.name == name else b for b in self.bodies]
        return Tree(bodies, self.joints, name=self.name)

    def with_params(self, params: Mapping[str, float], parametrization: str = "physical") -> Tree:
        """A copy of the tree holding the values in ``params`` (e.g. identified ones).

        ``params`` uses the names of :meth:`system` in the given parametrisation (standard values are
        mapped to the physical ones the bodies hold, :func:`~jaxlag.bodies.standard_to_physical`); names
        that are not in ``params`` keep the tree's values, names that belong to no body or joint extra
        of the tree raise ``ValueError``.
        """
        fields = body_fields(parametrization, self.planar)
        own = {f"{b}.{f}" for b in self.moving_bodies for f in fields}
        own |= {f"{j.name}.{k}" for j in self.joints for k in EXTRAS if getattr(j, k) is not None}
        unknown = [k for k in params if k not in own]
        if unknown:
            raise ValueError(
                f"{self.name}: with_params got names {unknown} that are no parameter of the tree "
                f"({parametrization} parametrisation); its parameters are {sorted(own)}"
            )
        values = {k: float(v) for k, v in params.items()}
        bodies = []
        for b in self.bodies:
            mine = {f: values[f"{b.name}.{f}"] for f in fields if f"{b.name}.{f}" in values}
            if not mine:
                bodies.append(b)
                continue
            current = {f"x.{k}": v for k, v in b.physical().items()}
            if parametrization == "standard":
                current = physical_to_standard(current)
            if all(current[f"x.{f}"] == v for f, v in mine.items()):  # unchanged: keep the exact values
                bodies.append(b)
                continue
            current.update({f"x.{f}": v for f, v in mine.items()})
            if parametrization == "standard":
                current = standard_to_physical(current)
            ph = {k[2:]: float(v) for k, v in current.items()}
            if self.planar:
                bodies.append(replace(b, mass=ph["m"], com=(ph["com_x"], ph["com_y"]), inertia=ph["Izz"]))
            else:
                inertia = tuple(ph[k] for k in ("Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz"))
                bodies.append(replace(b, mass=ph["m"], com=(ph["com_x"], ph["com_y"], ph["com_z"]), inertia=inertia))
        joints = [
            replace(j, **{k: values[f"{j.name}.{k}"] for k in EXTRAS if f"{j.name}.{k}" in values}) for j in self.joints
        ]
        return Tree(bodies, joints, name=self.name)

    # ------------------------------------------------------------------ the system
    def parameters(self, parametrization: str = "physical") -> dict[str, float]:
        """The parameter names and default values of :meth:`system`: every moving body's inertial
        fields (:data:`~jaxlag.bodies.PHYSICAL` or :data:`~jaxlag.bodies.STANDARD`, planar variants),
        then every joint's extras that are not ``None`` (:data:`EXTRAS` order)."""
        fields = body_fields(parametrization, self.planar)
        out: dict[str, float] = {}
        for b in self.moving_bodies:
            ph = {f"{b}.{k}": v for k, v in self.body(b).physical().items()}
            if parametrization == "standard":
                ph = physical_to_standard(ph)
            out.update({f"{b}.{f}": float(ph[f"{b}.{f}"]) for f in fields})
        for i in self.order:
            j = self.joints[i]
            for k in EXTRAS:
                if getattr(j, k) is not None:
                    out[f"{j.name}.{k}"] = getattr(j, k)
        return out

    def system(
        self,
        *,
        parametrization: str = "physical",
        gravity: Sequence[float] | None = None,
        actuated: Sequence[str] | None = None,
        point_forces: Mapping[str, tuple] | None = None,
        coulomb_shape: str = "tanh",
        coulomb_smoothing: float = 0.01,
        rotor_model: str = "armature",
        name: str | None = None,
        metadata: Mapping[str, object] | None = None,
    ) -> LagrangianSystem:
        """The tree's :class:`~jaxlag.LagrangianSystem` (energies as in the module docstring).

        Args:
            parametrization: ``"physical"`` (``<b>.m, com_x, com_y, com_z, Ixx, Ixy, Ixz, Iyy, Iyz, Izz``,
                inertia about the COM) or ``"standard"`` (``<b>.m, mx, my, mz, Ixx, Ixy, Iyy, Ixz, Iyz,
                Izz``, first moments and inertia about the body frame: the dynamics are linear in these);
                see :mod:`jaxlag.bodies.inertia`.
            gravity: the gravity vector in world axes (default ``(0, 0, −9.81)``; planar ``(0, −9.81)``).
                A constant, not a parameter (so the dynamics stay linear in the inertial parameters).
            actuated: the joints that get a torque input ``tau_<joint>`` (default: every coordinate).
            point_forces: ``{name: (body, point)}``: a force in world axes at ``point`` (body frame),
                inputs ``name.fx, name.fy(, name.fz)``.
            coulomb_shape: ``"tanh"`` or ``"atan"``, the smoothed sign of the Coulomb friction.
            coulomb_smoothing: ε in ``tanh(w/ε)`` / ``atan(w/ε)`` [rad/s or m/s], > 0.
            rotor_model: ``"armature"`` or ``"on_parent"`` (module docstring).
            name: the system's name (default: the tree's).
            metadata: extra metadata entries (the system always stores ``q0``, ``qd0`` (zeros) and
                ``"bodies"``: the tree as plain data and these options, for :func:`~jaxlag.bodies.to_urdf`).

        Returns:
            The system: coordinates :attr:`coordinates`, inputs ``tau_<joint>...`` then the point-force
            components, parameters :meth:`parameters` with units.

        Raises:
            ValueError: an unknown option value, a joint in ``actuated`` that is not a coordinate, a point
                force on a body that does not move or with a point of the wrong length.

        Example:
            >>> from jaxlag.bodies import Body, Joint, Tree
            >>> tree = Tree([Body("rod", 1.0, (0.0, -0.5), 0.01)],
            ...             [Joint("hinge", "world", "rod", xyz=(0.0, 0.0), rpy=0.0)])
            >>> tree.system(parametrization="standard").parameter_names
            ('rod.m', 'rod.mx', 'rod.my', 'rod.Izz')
        """
        fields = body_fields(parametrization, self.planar)
        if coulomb_shape not in COULOMB_SHAPES:
            raise ValueError(f"coulomb_shape must be one of {list(COULOMB_SHAPES)}, got {coulomb_shape!r}")
        if rotor_model not in ROTOR_MODELS:
            raise ValueError(f"rotor_model must be one of {list(ROTOR_MODELS)}, got {rotor_model!r}")
        eps = _floats(coulomb_smoothing, 1, "coulomb_smoothing")[0]
        if eps <= 0:
            raise ValueError(f"coulomb_smoothing must be > 0, got {coulomb_smoothing!r}")
        dim = 2 if self.planar else 3
        g = _floats(
            (0.0, -9.81) if self.planar and gravity is None else (0.0, 0.0, -9.81) if gravity is None else gravity,
            dim,
            f"gravity ({'planar: (gx, gy)' if self.planar else '(gx, gy, gz)'})",
        )
        coords = self.coordinates
        if actuated is None:
            actuated = coords
        actuated = tuple(actuated)
        bad = [a for a in actuated if a not in coords]
        if bad:
            raise ValueError(
                f"{self.name}: actuated joints {bad} are not coordinates; the coordinates are {list(coords)}"
            )
        spec = self._spec(g)
        moving = self.moving_bodies
        bodies = tuple((b, tuple(f"{b}.{f}" for f in fields)) for b in moving)
        slot = {rec[3]: k for k, rec in enumerate(spec)}  # child body -> record index
        extras = []
        for k, rec in enumerate(spec):
            j = self.joint(rec[0])
            if j.movable:
                extras.append(
                    (
                        k,
                        tuple(f"{j.name}.{e}" if getattr(j, e) is not None else None for e in EXTRAS),
                        j.gear_ratio,
                        j.rest,
                    )
                )
        extras = tuple(extras)
        inputs = [f"tau_{a}" for a in actuated]
        forces = []
        for fname, value in (point_forces or {}).items():
            try:
                body, point = value
            except (TypeError, ValueError):
                raise ValueError(
                    f"point_forces[{fname!r}] must be (body name, point in the body frame), got {value!r}"
                ) from None
            if body not in moving:
                raise ValueError(
                    f"point_forces[{fname!r}]: body {body!r} does not move (or is no body of the tree), "
                    f"so a force on it does no work; the moving bodies are {list(moving)}"
                )
            point = _floats(point, dim, f"point_forces[{fname!r}] point")
            start = len(inputs)
            inputs += [f"{fname}.f{c}" for c in "xyz"[:dim]]
            forces.append(
                PointForce(
                    point=partial(_point, spec, slot[body], point), force=partial(_input_slice, start, dim), name=fname
                )
            )
        input_index = tuple((coords.index(a), i) for i, a in enumerate(actuated))
        kin = partial(_kinetic_planar if self.planar else _kinetic, spec, bodies, extras, parametrization, rotor_model)
        pot = partial(_potential_planar if self.planar else _potential, spec, bodies, extras, parametrization)
        diss = partial(_dissipation, spec, extras) if any(e[1][0] for e in extras) else None
        gen = None
        if input_index or any(e[1][1] or e[1][4] for e in extras):
            gen = partial(_generalized, spec, extras, input_index, len(coords), coulomb_shape, eps)
        params = self.parameters(parametrization)
        meta = {
            "q0": (0.0,) * len(coords),
            "qd0": (0.0,) * len(coords),
            "bodies": {
                "tree": self.to_data(),
                "parametrization": parametrization,
                "gravity": g,
                "actuated": actuated,
                "point_forces": {k: (v[0], tuple(float(x) for x in v[1])) for k, v in (point_forces or {}).items()},
                "coulomb_shape": coulomb_shape,
                "coulomb_smoothing": eps,
                "rotor_model": rotor_model,
            },
            **(metadata or {}),
        }
        return LagrangianSystem(
            kinetic=kin,
            potential=pot,
            dissipation=diss,
            forces=tuple(forces),
            generalized_forces=gen,
            coordinates=coords,
            inputs=tuple(inputs),
            parameters=params,
            name=name or self.name,
            units=self._units(params, actuated, inputs),
            metadata=meta,
        )

    def _units(self, params, actuated, inputs) -> dict[str, str]:
        lin = {j.name: j.kind == "prismatic" for j in self.joints}
        u: dict[str, str] = {}
        for c in self.coordinates:
            u[c] = "m" if lin[c] else "rad"
        for k in params:
            owner, f = k.rsplit(".", 1)
            if f == "m":
                u[k] = "kg"
            elif f.startswith("com_"):
                u[k] = "m"
            elif f in ("mx", "my", "mz"):
                u[k] = "kg m"
            elif f.startswith("I"):
                u[k] = "kg m^2"
            elif f == "damping":
                u[k] = "N s/m" if lin[owner] else "N m s/rad"
            elif f in ("coulomb", "offset"):
                u[k] = "N" if lin[owner] else "N m"
            elif f == "rotor_inertia":
                u[k] = "kg" if lin[owner] else "kg m^2"
            elif f == "stiffness":
                u[k] = "N/m" if lin[owner] else "N m/rad"
        for a in actuated:
            u[f"tau_{a}"] = "N" if lin[a] else "N m"
        for i in inputs:
            if "." in i:
                u[i] = "N"
        return u

    def _spec(self, g) -> tuple:
        """The plain-data layout the energy functions close over (one record per joint, depth first):
        ``(joint, kind, parent record or -1, child, R_o or angle, p_o, axis, canon, source, static)``."""
        planar = self.planar
        coords = self.coordinates
        byname = {j.name: j for j in self.joints}
        moving = set(self.moving_bodies)
        static = {self.root: (0.0, np.zeros(2))} if planar else {self.root: (np.eye(3), np.zeros(3))}
        recs = []
        pos = {}
        for i in self.order:
            j = self.joints[i]
            if planar:
                Ro, po = j.rpy[0], j.xyz
            else:
                R = _snapped(rpy_to_matrix(j.rpy))
                Ro = None if j.rpy == (0.0, 0.0, 0.0) else tuple(R.reshape(-1).tolist())
                po = j.xyz
            if j.parent in static:  # a parent fixed to the world: the joint frame is a constant
                Rp, pp = static[j.parent]
                if planar:
                    ang = Rp + j.rpy[0]
                    pJ = pp + _rot2(Rp) @ np.asarray(j.xyz)
                    frame = (ang, tuple(pJ.tolist()))
                else:
                    RJ = _snapped(Rp @ rpy_to_matrix(j.rpy))
                    pJ = pp + Rp @ np.asarray(j.xyz)
                    frame = (tuple(RJ.reshape(-1).tolist()), tuple(pJ.tolist()))
                if not j.movable:
                    static[j.child] = (
                        (frame[0], np.asarray(frame[1]))
                        if planar
                        else (np.asarray(frame[0]).reshape(3, 3), np.asarray(frame[1]))
                    )
                    continue
                parent = -1
            else:
                frame = None
                parent = pos[j.parent]
            if j.child not in moving:  # cannot happen: a child of a moving body moves
                raise AssertionError(j.child)
            canon = None
            ax = j.axis
            if not planar and j.kind == "revolute":
                nz = [k for k in range(3) if ax[k] != 0.0]
                if len(nz) == 1:
                    canon = (nz[0], 1.0 if ax[nz[0]] > 0 else -1.0)
            if j.movable:
                if j.mimic is None:
                    src = (coords.index(j.name), 1.0, 0.0)
                else:
                    lead = byname[j.mimic[0]]
                    src = (coords.index(lead.name), j.mimic[1], j.mimic[2])
            else:
                src = None
            pos[j.child] = len(recs)
            recs.append((j.name, j.kind, parent, j.child, Ro, tuple(po), tuple(ax), canon, src, frame, g))
        return tuple(recs)

    def to_data(self) -> dict:
        """The tree as plain data (dicts, tuples, floats, strings): :meth:`from_data` rebuilds it."""
        return {
            "name": self.name,
            "bodies": tuple((b.name, b.mass, b.com, b.inertia) for b in self.bodies),
            "joints": tuple(
                {
                    k: getattr(j, k)
                    for k in (
                        "name",
                        "parent",
                        "child",
                        "type",
                        "xyz",
                        "rpy",
                        "axis",
                        "mimic",
                        *EXTRAS,
                        "gear_ratio",
                        "rest",
                        "limit",
                    )
                }
                for j in self.joints
            ),
        }

    @classmethod
    def from_data(cls, data: Mapping) -> Tree:
        """The tree that :meth:`to_data` described."""
        bodies = [Body(n, m, c, i[0] if len(i) == 1 else i) for n, m, c, i in data["bodies"]]
        joints = [Joint(**dict(j)) for j in data["joints"]]
        return cls(bodies, joints, name=data["name"])

    def frames(self, q) -> dict:
        """World pose of every body frame at the coordinates ``q``: ``{body: (R, p)}`` (spatial: 3×3
        rotation and position; planar: angle and position). JAX arrays for moving bodies."""
        spec = self._spec(jnp.zeros(2 if self.planar else 3))
        out = {}
        poses = _world_poses(spec, jnp.asarray(q), self.planar)
        for rec, pose in zip(spec, poses, strict=True):
            out[rec[3]] = pose
        # bodies fixed to the world
        for b in self.bodies:
            if b.name not in out:
                out[b.name] = _static_pose(self, b.name)
        return out


def _static_pose(tree: Tree, name: str):
    planar = tree.planar
    chain = []
    cur = name
    byc = {j.child: j for j in tree.joints}
    while cur in byc:
        chain.append(byc[cur])
        cur = byc[cur].parent
    R, p = (0.0, np.zeros(2)) if planar else (np.eye(3), np.zeros(3))
    for j in reversed(chain):
        if planar:
            p = p + _rot2(R) @ np.asarray(j.xyz)
            R = R + j.rpy[0]
        else:
            p = p + R @ np.asarray(j.xyz)
            R = R @ rpy_to_matrix(j.rpy)
    return R, p


def _dupes(names, what):
    seen, dup = set(), []
    for n in names:
        if n in seen:
            dup.append(n)
        seen.add(n)
    if dup:
        raise ValueError(f"{what} names must be unique; repeated: {sorted(set(dup))}")


def _snapped(R: np.ndarray) -> np.ndarray:
    """``R`` with entries within 1e-15 of 0 or ±1 made exact: a quarter turn's ``cos(π/2) = 6.1e-17`` is zero,
    so the energies' constant folding drops its products (issue 19: the 6-DOF test arm's quarter-turn joint
    frames were 96 multiplications by 6.1e-17 in its scalarized vector field, each differentiated again).
    The rotation changes by less than one unit in the last place of its unit entries."""
    R = np.array(R, dtype=float)
    R[np.abs(R) < 1e-15] = 0.0
    near = np.abs(np.abs(R) - 1.0) < 1e-15
    R[near] = np.sign(R[near])
    return R


def _rot2(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


# ---------------------------------------------------------------------------------------------- kinematics
# Everything below is traced. The energies are written in scalars: a value is a Python float (a constant of
# the tree) or a JAX scalar, vectors are tuples of them, and the helpers fold constants (x·0, x·1, x+0) in
# Python, so the traced program holds only the arithmetic the geometry needs (the 6-DOF arm's kinetic energy
# is a few hundred scalar operations) and the autodiff EOM, the scalarizer and XLA have little to chew on.


def _c(x) -> bool:
    return isinstance(x, float)


def _mul(a, b):
    if _c(a):
        if a == 0.0:
            return 0.0
        if a == 1.0:
            return b
        if a == -1.0:
            return _neg(b)
        if _c(b):
            return a * b
    elif _c(b):
        return _mul(b, a)
    return a * b


def _add(a, b):
    if _c(a) and a == 0.0:
        return b
    if _c(b) and b == 0.0:
        return a
    return a + b


def _neg(a):
    return -a


def _sub(a, b):
    if _c(b) and b == 0.0:
        return a
    if _c(a) and a == 0.0:
        return _neg(b)
    return a - b


def _sum(*xs):
    out = 0.0
    for x in xs:
        out = _add(out, x)
    return out


def _vadd(a, b):
    return tuple(_add(x, y) for x, y in zip(a, b, strict=True))


def _vscale(s, v):
    return tuple(_mul(s, x) for x in v)


def _dot(a, b):
    return _sum(*(_mul(x, y) for x, y in zip(a, b, strict=True)))


def _cross(a, b):
    return (
        _sub(_mul(a[1], b[2]), _mul(a[2], b[1])),
        _sub(_mul(a[2], b[0]), _mul(a[0], b[2])),
        _sub(_mul(a[0], b[1]), _mul(a[1], b[0])),
    )


def _matT(R, x):
    """``Rᵀ x`` for a constant R (9 floats, row-major) or the identity (``None``)."""
    if R is None:
        return tuple(x)
    return tuple(_sum(*(_mul(R[3 * r + col], x[r]) for r in range(3))) for col in range(3))


def _rotT(axis, canon, c, s, x):
    """``Rot(axis, θ)ᵀ x`` with ``c = cos θ``, ``s = sin θ`` (a change to the child's coordinates)."""
    if canon is not None:
        k, sign = canon
        i, j = (k + 1) % 3, (k + 2) % 3
        if sign < 0:
            s = _neg(s)
        y = [0.0, 0.0, 0.0]
        y[i] = _add(_mul(c, x[i]), _mul(s, x[j]))
        y[j] = _sub(_mul(c, x[j]), _mul(s, x[i]))
        y[k] = x[k]
        return tuple(y)
    a = tuple(float(v) for v in axis)
    ax = _dot(a, x)
    axc = _sub(ax, _mul(c, ax))  # (1 - c)(a·x)
    cr = _cross(a, x)
    return tuple(_add(_sub(_mul(c, x[r]), _mul(s, cr[r])), _mul(axc, a[r])) for r in range(3))


def _scalars(v, n):
    return [v[i] for i in range(n)] if v is not None else None


def _joint_values(src, qs):
    c, mult, off = src
    return _add(_mul(mult, qs[c]), off)


def _joint_rate(src, qds):
    c, mult, _ = src
    return _mul(mult, qds[c])


def _walk(spec, q, qd):
    """Per record: ``(ω, v, g_b, s, q_j, w_j, ω_J·axis)`` of the child body in its own frame (``ω``, ``v``,
    ``w_j`` and the last are ``None`` without ``qd``)."""
    n = q.shape[0]
    qs, qds = _scalars(q, n), _scalars(qd, n)
    vel = qd is not None
    out = []
    zero = (0.0, 0.0, 0.0)
    for _name, kind, parent, _child, Ro, po, axis, canon, src, frame, g in spec:
        if parent < 0:
            RJ, pJ = np.asarray(frame[0]).reshape(3, 3), np.asarray(frame[1])
            gJ = tuple(float(x) for x in RJ.T @ np.asarray(g))
            sJ = float(np.dot(np.asarray(g), pJ))
            wJ = vJ = zero
        else:
            om, v, gb, s, *_ = out[parent]
            gJ = _matT(Ro, gb)
            sJ = _add(s, _dot(gb, po))
            if vel:
                wJ = _matT(Ro, om)
                vJ = _matT(Ro, _vadd(v, _cross(om, po)))
        qj = _joint_values(src, qs) if src is not None else None
        wj = _joint_rate(src, qds) if (src is not None and vel) else None
        a = tuple(float(x) for x in axis)
        axis_rate = _dot(wJ, a) if (vel and kind != "fixed") else None
        omc = vc = None
        if kind == "revolute":
            c, sn = jnp.cos(qj), jnp.sin(qj)
            gc, sc = _rotT(axis, canon, c, sn, gJ), sJ
            if vel:
                omc = _vadd(_rotT(axis, canon, c, sn, wJ), _vscale(wj, a))
                vc = _rotT(axis, canon, c, sn, vJ)
        elif kind == "prismatic":
            gc, sc = gJ, _add(sJ, _mul(_dot(gJ, a), qj))
            if vel:
                omc = wJ
                vc = _vadd(_vadd(vJ, _cross(wJ, _vscale(qj, a))), _vscale(wj, a))
        else:
            gc, sc = gJ, sJ
            if vel:
                omc, vc = wJ, vJ
        out.append((omc, vc, gc, sc, qj, wj, axis_rate))
    return out


def _rot2T(c, s, x):
    return (_add(_mul(c, x[0]), _mul(s, x[1])), _sub(_mul(c, x[1]), _mul(s, x[0])))


def _walk_planar(spec, q, qd):
    """Planar :func:`_walk`: ``(ω, v, g_b, s, q_j, w_j, ω_J·axis)``, ω a scalar, v and g_b 2-vectors."""
    n = q.shape[0]
    qs, qds = _scalars(q, n), _scalars(qd, n)
    vel = qd is not None
    out = []
    for _name, kind, parent, _child, phi, po, axis, _canon, src, frame, g in spec:
        if parent < 0:
            ang, pJ = frame
            gJ = tuple(float(x) for x in _rot2(ang).T @ np.asarray(g))
            sJ = float(np.dot(np.asarray(g), np.asarray(pJ)))
            wJ, vJ = 0.0, (0.0, 0.0)
        else:
            om, v, gb, s, *_ = out[parent]
            cphi, sphi = math.cos(phi), math.sin(phi)
            gJ = _rot2T(cphi, sphi, gb)
            sJ = _add(s, _dot(gb, po))
            if vel:
                wJ = om
                vJ = _rot2T(cphi, sphi, _vadd(v, (_mul(-po[1], om), _mul(po[0], om))))
        qj = _joint_values(src, qs) if src is not None else None
        wj = _joint_rate(src, qds) if (src is not None and vel) else None
        omc = vc = axis_rate = None
        if kind == "revolute":
            sign = float(axis[2])
            c, sn = jnp.cos(qj), _mul(sign, jnp.sin(qj))
            gc, sc = _rot2T(c, sn, gJ), sJ
            if vel:
                omc = _add(wJ, _mul(sign, wj))
                vc = _rot2T(c, sn, vJ)
                axis_rate = _mul(sign, wJ)
        elif kind == "prismatic":
            a = tuple(float(x) for x in axis)
            gc, sc = gJ, _add(sJ, _mul(_dot(gJ, a), qj))
            if vel:
                omc = wJ
                wq = _mul(wJ, qj)
                vc = _vadd(_vadd(vJ, (_mul(-a[1], wq), _mul(a[0], wq))), _vscale(wj, a))
        else:
            gc, sc = gJ, sJ
            if vel:
                omc, vc = wJ, vJ
        out.append((omc, vc, gc, sc, qj, wj, axis_rate))
    return out


def _world_poses(spec, q, planar):
    """World ``(R, p)`` (planar ``(angle, p)``) of every record's child body (arrays; for point forces)."""
    out = []
    qs = _scalars(q, q.shape[0])
    for _name, kind, parent, _child, Ro, po, axis, _canon, src, frame, _g in spec:
        qj = _joint_values(src, qs) if src is not None else None
        if planar:
            if parent < 0:
                angJ, pJ = frame[0], jnp.asarray(frame[1])
            else:
                ang, p = out[parent]
                angJ = ang + Ro
                pJ = p + _rot2_j(ang) @ jnp.asarray(po)
            if kind == "revolute":
                out.append((angJ + axis[2] * qj, pJ))
            elif kind == "prismatic":
                out.append((angJ, pJ + _rot2_j(angJ) @ (jnp.asarray(axis) * qj)))
            else:
                out.append((angJ, pJ))
            continue
        if parent < 0:
            RJ, pJ = jnp.asarray(np.asarray(frame[0]).reshape(3, 3)), jnp.asarray(frame[1])
        else:
            R, p = out[parent]
            RJ = R if Ro is None else R @ jnp.asarray(np.asarray(Ro).reshape(3, 3))
            pJ = p + R @ jnp.asarray(po)
        a = jnp.asarray(axis)
        if kind == "revolute":
            c, s = jnp.cos(qj), jnp.sin(qj)
            K = jnp.asarray(np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]))
            Rj = c * jnp.eye(3) + s * K + (1.0 - c) * jnp.outer(a, a)
            out.append((RJ @ Rj, pJ))
        elif kind == "prismatic":
            out.append((RJ, pJ + RJ @ (a * qj)))
        else:
            out.append((RJ, pJ))
    return out


def _rot2_j(a):
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])


# ---------------------------------------------------------------------------------------------- energies
def _quad(om, ixx, ixy, ixz, iyy, iyz, izz):
    """``ωᵀ I ω`` for the symmetric I."""
    wx, wy, wz = om
    diag = _sum(_mul(ixx, _mul(wx, wx)), _mul(iyy, _mul(wy, wy)), _mul(izz, _mul(wz, wz)))
    off = _sum(_mul(ixy, _mul(wx, wy)), _mul(ixz, _mul(wx, wz)), _mul(iyz, _mul(wy, wz)))
    return _add(diag, _mul(2.0, off))


def _body_kinetic(om, v, p, names, parametrization):
    if parametrization == "physical":
        m, cx, cy, cz, ixx, ixy, ixz, iyy, iyz, izz = (p[k] for k in names)
        vc = _vadd(v, _cross(om, (cx, cy, cz)))
        return _mul(0.5, _add(_mul(m, _dot(vc, vc)), _quad(om, ixx, ixy, ixz, iyy, iyz, izz)))
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = (p[k] for k in names)
    lin = _mul(0.5, _add(_mul(m, _dot(v, v)), _quad(om, ixx, ixy, ixz, iyy, iyz, izz)))
    return _add(lin, _dot(v, _cross(om, (hx, hy, hz))))


def _body_potential(gb, s, p, names, parametrization, dim):
    m = p[names[0]]
    first = tuple(p[k] for k in names[1 : 1 + dim])
    if parametrization == "physical":
        return _neg(_mul(m, _add(s, _dot(gb, first))))
    return _neg(_add(_mul(m, s), _dot(gb, first)))


def _rotor_energy(extras, states, p, rotor_model, spec):
    T = 0.0
    for k, names, gear, _rest in extras:
        if names[2] is None:
            continue
        wj, axis_rate = states[k][5], states[k][6]
        spin = _mul(gear, wj)
        if rotor_model == "on_parent" and spec[k][1] == "revolute":
            spin = _add(spin, axis_rate)
        T = _add(T, _mul(0.5, _mul(p[names[2]], _mul(spin, spin))))
    return T


def _scalar_out(x, *like):
    return jnp.asarray(x, dtype=jnp.result_type(*like, float))


def _kinetic(spec, bodies, extras, parametrization, rotor_model, q, qd, p):
    states = _walk(spec, q, qd)
    T = _sum(
        *(_body_kinetic(states[k][0], states[k][1], p, names, parametrization) for k, (_b, names) in enumerate(bodies))
    )
    return _scalar_out(_add(T, _rotor_energy(extras, states, p, rotor_model, spec)), q, qd)


def _potential(spec, bodies, extras, parametrization, q, p):
    states = _walk(spec, q, None)
    V = _sum(
        *(
            _body_potential(states[k][2], states[k][3], p, names, parametrization, 3)
            for k, (_b, names) in enumerate(bodies)
        )
    )
    return _scalar_out(_add(V, _spring_energy(extras, states, p)), q)


def _kinetic_planar(spec, bodies, extras, parametrization, rotor_model, q, qd, p):
    states = _walk_planar(spec, q, qd)
    T = 0.0
    for k, (_body, names) in enumerate(bodies):
        om, v = states[k][0], states[k][1]
        if parametrization == "physical":
            m, cx, cy, izz = (p[n] for n in names)
            vc = _vadd(v, (_neg(_mul(om, cy)), _mul(om, cx)))
            T = _add(T, _mul(0.5, _add(_mul(m, _dot(vc, vc)), _mul(izz, _mul(om, om)))))
        else:
            m, hx, hy, izz = (p[n] for n in names)
            lin = _mul(0.5, _add(_mul(m, _dot(v, v)), _mul(izz, _mul(om, om))))
            T = _add(T, _add(lin, _mul(om, _sub(_mul(v[1], hx), _mul(v[0], hy)))))
    return _scalar_out(_add(T, _rotor_energy(extras, states, p, rotor_model, spec)), q, qd)


def _potential_planar(spec, bodies, extras, parametrization, q, p):
    states = _walk_planar(spec, q, None)
    V = _sum(
        *(
            _body_potential(states[k][2], states[k][3], p, names, parametrization, 2)
            for k, (_b, names) in enumerate(bodies)
        )
    )
    return _scalar_out(_add(V, _spring_energy(extras, states, p)), q)


def _spring_energy(extras, states, p):
    V = 0.0
    for k, names, _gear, rest in extras:
        if names[3] is not None:
            d = _sub(states[k][4], rest)
            V = _add(V, _mul(0.5, _mul(p[names[3]], _mul(d, d))))
    return V


def _dissipation(spec, extras, q, qd, p):
    qds = _scalars(qd, qd.shape[0])
    D = 0.0
    for k, names, _gear, _rest in extras:
        if names[0] is not None:
            w = _joint_rate(spec[k][8], qds)
            D = _add(D, _mul(0.5, _mul(p[names[0]], _mul(w, w))))
    return _scalar_out(D, q, qd)


def _generalized(spec, extras, input_index, n, shape, eps, t, q, qd, p, u):
    qds = _scalars(qd, n)
    Q = [0.0] * n
    for c, i in input_index:
        Q[c] = _add(Q[c], u[i])
    for k, names, _gear, _rest in extras:
        src = spec[k][8]
        c, mult, _ = src
        f = 0.0
        if names[1] is not None:
            w = _joint_rate(src, qds)
            x = w / eps
            sgn = jnp.tanh(x) if shape == "tanh" else jnp.arctan(x)
            f = _sub(f, _mul(p[names[1]], sgn))
        if names[4] is not None:
            f = _sub(f, p[names[4]])
        Q[c] = _add(Q[c], _mul(mult, f))
    dtype = jnp.result_type(q, qd, float)
    return jnp.stack([jnp.asarray(x, dtype=dtype) for x in Q])


def _point(spec, k, point, q, p):
    planar = len(point) == 2
    R, x = _world_poses(spec, q, planar)[k]
    if planar:
        return x + _rot2_j(R) @ jnp.asarray(point)
    return x + R @ jnp.asarray(point)


def _input_slice(start, dim, t, q, qd, p, u):
    return u[start : start + dim]
