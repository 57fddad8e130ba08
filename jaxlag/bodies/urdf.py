"""URDF import and export for :mod:`jaxlag.bodies` (standard library XML parser only).

Reading (:func:`read_urdf`, :func:`from_urdf`)
    ``<link>``: the ``<inertial>`` block (``origin xyz`` = centre of mass in the link frame, ``origin rpy``
    = the axes the ``<inertia>`` tensor is written in, which are turned into the link axes:
    ``I_link = R I Rᵀ``; ``mass``; ``inertia`` about the centre of mass). A link without ``<inertial>``
    has zero mass and inertia. ``<joint>``: ``type`` (revolute, continuous, prismatic, fixed), ``parent``,
    ``child``, ``origin xyz rpy``, ``axis`` (default x), ``limit`` (kept for export), ``dynamics damping
    friction`` (the defaults of ``<joint>.damping`` and ``<joint>.coulomb``), ``mimic joint multiplier
    offset``. A parent link that is not declared (URDF's ``world``) is the fixed base. Visual, collision,
    transmission, gazebo and calibration elements carry no dynamics and are not read. ``floating`` and
    ``planar`` joints, closed loops, several roots, unknown links and malformed numbers raise
    ``ValueError`` naming the element.
Extras that URDF has no field for
    Rotor inertias (with gear ratio), springs (with rest position) and torque offsets are written by
    :func:`to_urdf` into one extension element, which :func:`read_urdf` reads back (other URDF readers
    ignore it)::

        <jaxlag><joint_extras name="joint1" rotor_inertia="1e-4" gear_ratio="6" stiffness="2" rest="0"
                              offset="0.1"/></jaxlag>
Writing (:func:`to_urdf`)
    Values (e.g. identified ones) are written into a copy of a template URDF (by default the tree is
    written from scratch): only the links and joints whose values changed are touched, a changed
    ``<inertial>`` is written with ``rpy="0 0 0"`` and the tensor in link axes, numbers as Python's
    shortest round-trip ``repr``. So reading, writing and reading again gives an equal system.
"""

from __future__ import annotations

import copy
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..system import LagrangianSystem
from .tree import EXTRAS, Body, Joint, Tree, rpy_to_matrix

__all__ = ["read_urdf", "from_urdf", "to_urdf"]

_FILE = "file"


def _text(source) -> tuple[str, str]:
    """``(xml text, where)`` from a path or an XML string."""
    if isinstance(source, bytes):
        return source.decode("utf-8"), "<urdf bytes>"
    if isinstance(source, (str, os.PathLike)):
        s = os.fspath(source)
        if s.lstrip().startswith("<"):
            return s, "<urdf string>"
        p = Path(s)
        if not p.is_file():
            raise ValueError(f"URDF file {s!r} does not exist (give a path to a .urdf file or the XML text itself)")
        try:
            return p.read_text(encoding="utf-8"), str(p)
        except UnicodeDecodeError:
            raise ValueError(f"URDF file {s!r} is not UTF-8 text") from None
    raise TypeError(f"a URDF is a path or XML text, got {type(source).__name__}")


def _parse(text: str, where: str) -> ET.Element:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise ValueError(f"{where}: not well-formed XML ({e})") from None
    if root.tag != "robot":
        raise ValueError(f"{where}: the root element is <{root.tag}>, a URDF's is <robot>")
    return root


def _nums(el, attr: str, n: int, default, where: str) -> tuple[float, ...]:
    raw = el.get(attr) if el is not None else None
    if raw is None:
        return tuple(default)
    try:
        vals = tuple(float(x) for x in raw.split())
    except ValueError:
        raise ValueError(f"{where}: attribute {attr}={raw!r} is not {n} number(s)") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{where}: attribute {attr}={raw!r} must hold {n} finite number(s)")
    return vals


def _num(el, attr: str, default, where: str) -> float | None:
    if el is None or el.get(attr) is None:
        return default
    return _nums(el, attr, 1, (default,), where)[0]


def _link_body(link: ET.Element, where: str, planar: bool) -> Body:
    name = link.get("name")
    inertial = link.find("inertial")
    w = f"{where}: link {name!r}"
    if inertial is None:
        return Body(name, 0.0, (0.0, 0.0) if planar else (0.0, 0.0, 0.0), 0.0 if planar else (0.0,) * 6)
    origin = inertial.find("origin")
    xyz = _nums(origin, "xyz", 3, (0.0, 0.0, 0.0), f"{w} <inertial><origin>")
    rpy = _nums(origin, "rpy", 3, (0.0, 0.0, 0.0), f"{w} <inertial><origin>")
    mass_el = inertial.find("mass")
    mass = _num(mass_el, "value", 0.0, f"{w} <mass>")
    iel = inertial.find("inertia")
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    ixx, ixy, ixz, iyy, iyz, izz = (_num(iel, k, 0.0, f"{w} <inertia>") for k in keys)
    if planar:
        if rpy[0] != 0.0 or rpy[1] != 0.0:
            raise ValueError(f"{w}: a planar tree needs inertial axes turned about z only, got rpy={rpy}")
        return Body(name, mass, xyz[:2], izz)
    if rpy != (0.0, 0.0, 0.0):
        R = rpy_to_matrix(rpy)
        I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        I = R @ I @ R.T
        ixx, ixy, ixz, iyy, iyz, izz = (float(I[a, b]) for a, b in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))
    return Body(name, mass, xyz, (ixx, ixy, ixz, iyy, iyz, izz))


def _extras_table(root: ET.Element, where: str) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for ext in root.findall("jaxlag"):
        for el in ext.findall("joint_extras"):
            name = el.get("name")
            w = f"{where}: <jaxlag><joint_extras name={name!r}>"
            if not name:
                raise ValueError(f"{where}: a <jaxlag><joint_extras> element has no name")
            unknown = sorted(set(el.attrib) - {"name", "rotor_inertia", "gear_ratio", "stiffness", "rest", "offset"})
            if unknown:
                raise ValueError(f"{w}: unknown attributes {unknown}")
            out[name] = {k: _num(el, k, None, w) for k in el.attrib if k != "name"}
    return out


def read_urdf(source, *, fixed_base: bool = True, planar: bool = False) -> Tree:
    """Read a URDF into a :class:`~jaxlag.bodies.Tree` (the file's values, no options applied).

    Every joint-space value the file holds becomes the joint's default: ``<dynamics damping>`` →
    ``damping``, ``<dynamics friction>`` → ``coulomb``, the ``<jaxlag>`` extension → rotor inertia, gear
    ratio, stiffness, rest, offset (see the module docstring).

    Args:
        source: a path to a ``.urdf`` file, or the XML text.
        fixed_base: must be ``True``: the root link is fixed to the world (a floating base is not supported).
        planar: read a URDF whose movable joints all turn about ``±z`` (or slide in the x–y plane), with
            joint and inertial ``rpy`` about z only, as a planar tree (bodies ``m, com_x, com_y, Izz``;
            the other inertia components and all z offsets do not enter planar motion).

    Returns:
        The tree, named after the robot.

    Raises:
        ValueError: unreadable or malformed XML, a root element that is not ``<robot>``, a joint without
            parent or child, an unsupported joint type (``floating``, ``planar``), a closed loop, several
            roots, malformed numbers, a joint that is not planar when ``planar=True``, ``fixed_base=False``.
        TypeError: ``source`` is neither a path nor text.

    Example:
        >>> from jaxlag.bodies import read_urdf
        >>> tree = read_urdf('''<robot name="r"><link name="base"/>
        ...   <link name="arm"><inertial><mass value="1"/><origin xyz="0 0 -0.5"/>
        ...     <inertia ixx="0.01" iyy="0.01" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>
        ...   <joint name="j1" type="continuous"><parent link="base"/><child link="arm"/>
        ...     <axis xyz="1 0 0"/><dynamics damping="0.05"/></joint></robot>''')
        >>> tree.coordinates, tree.joint("j1").damping
        (('j1',), 0.05)
    """
    text, where = _text(source)
    if fixed_base is not True:
        raise ValueError(
            "from_urdf/read_urdf: a floating base (fixed_base=False) is not supported; jaxlag.bodies models a "
            "root link fixed to the world (add the base's motion as joints of your own if you need it)"
        )
    root = _parse(text, where)
    bodies = []
    for link in root.findall("link"):
        if not link.get("name"):
            raise ValueError(f"{where}: a <link> has no name")
        bodies.append(_link_body(link, where, planar))
    extras = _extras_table(root, where)
    joints = []
    for el in root.findall("joint"):
        name = el.get("name")
        w = f"{where}: joint {name!r}"
        if not name:
            raise ValueError(f"{where}: a <joint> has no name")
        jtype = el.get("type")
        if jtype in ("floating", "planar"):
            raise ValueError(
                f"{w} has type {jtype!r}, which jaxlag.bodies does not support"
                + (
                    " (a floating base; jaxlag.bodies models a fixed base)"
                    if jtype == "floating"
                    else " (write it as two prismatic joints and a revolute one)"
                )
            )
        if jtype is None:
            raise ValueError(f"{w} has no type (revolute, continuous, prismatic or fixed)")
        parent, child = el.find("parent"), el.find("child")
        if parent is None or not parent.get("link") or child is None or not child.get("link"):
            raise ValueError(f"{w} needs <parent link=...> and <child link=...>")
        origin = el.find("origin")
        xyz = _nums(origin, "xyz", 3, (0.0, 0.0, 0.0), f"{w} <origin>")
        rpy = _nums(origin, "rpy", 3, (0.0, 0.0, 0.0), f"{w} <origin>")
        axis = _nums(el.find("axis"), "xyz", 3, (1.0, 0.0, 0.0), f"{w} <axis>")
        lim = el.find("limit")
        limit = None
        if lim is not None:
            limit = tuple(_num(lim, k, None, f"{w} <limit>") for k in ("lower", "upper", "effort", "velocity"))
        dyn = el.find("dynamics")
        damping = _num(dyn, "damping", None, f"{w} <dynamics>")
        coulomb = _num(dyn, "friction", None, f"{w} <dynamics>")
        mim = el.find("mimic")
        mimic = None
        if mim is not None:
            if not mim.get("joint"):
                raise ValueError(f"{w} <mimic> needs joint=...")
            mimic = (
                mim.get("joint"),
                _num(mim, "multiplier", 1.0, f"{w} <mimic>"),
                _num(mim, "offset", 0.0, f"{w} <mimic>"),
            )
        ext = extras.pop(name, {})
        kw = {}
        if planar:
            if rpy[0] != 0.0 or rpy[1] != 0.0:
                raise ValueError(f"{w}: a planar tree needs joint origins turned about z only, got rpy={rpy}")
            if jtype == "prismatic":
                if axis[2] != 0.0:
                    raise ValueError(f"{w}: a planar prismatic joint slides in the x-y plane, got axis {axis}")
                axis = axis[:2]
            elif jtype != "fixed":
                if axis[0] != 0.0 or axis[1] != 0.0:
                    raise ValueError(f"{w}: a planar revolute joint turns about z, got axis {axis}")
            else:
                axis = None
            xyz, rpy = xyz[:2], rpy[2]
        if jtype == "fixed":
            axis = None if planar else (1.0, 0.0, 0.0)
            if damping is not None or coulomb is not None:
                damping = coulomb = None  # URDF allows <dynamics> on any joint; a fixed joint has no motion
        try:
            joints.append(
                Joint(
                    name,
                    parent.get("link"),
                    child.get("link"),
                    jtype,
                    xyz,
                    rpy,
                    axis,
                    mimic=mimic,
                    damping=damping,
                    coulomb=coulomb,
                    rotor_inertia=ext.get("rotor_inertia"),
                    gear_ratio=ext.get("gear_ratio", 1.0),
                    stiffness=ext.get("stiffness"),
                    rest=ext.get("rest", 0.0),
                    offset=ext.get("offset"),
                    limit=limit,
                    **kw,
                )
            )
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
    if extras:
        raise ValueError(f"{where}: <jaxlag><joint_extras> names joints {sorted(extras)} that the robot does not have")
    try:
        return Tree(bodies, joints, name=root.get("name") or "robot")
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


def _choose(option, tree: Tree, field: str, what: str) -> dict[str, float | None]:
    """The value of ``field`` per joint for an option ``"file" | True | False | names | {name: value}``."""
    movable = [j.name for j in tree.joints if j.movable]
    current = {j.name: getattr(tree.joint(j.name), field) for j in tree.joints if j.movable}
    if isinstance(option, str) and option == _FILE:
        return current
    if option is True:
        return {n: 0.0 if current[n] is None else current[n] for n in movable}
    if option is False or option is None:
        return {n: None for n in movable}
    if isinstance(option, Mapping):
        chosen = dict(option)
    elif isinstance(option, Sequence) and not isinstance(option, str):
        chosen = {n: 0.0 if current.get(n) is None else current[n] for n in option}
    else:
        raise ValueError(
            f"{what} must be 'file', True, False, a list of joint names or {{joint: value}}, got {option!r}"
        )
    bad = [n for n in chosen if n not in current]
    if bad:
        raise ValueError(f"{what} names {bad}, which are not movable joints; the movable joints are {movable}")
    return {n: chosen.get(n) for n in movable}


def from_urdf(
    source,
    *,
    parametrization: str = "physical",
    gravity: Sequence[float] | None = None,
    fixed_base: bool = True,
    planar: bool = False,
    damping="file",
    coulomb="file",
    rotor_inertia="file",
    stiffness="file",
    offset="file",
    actuated: Sequence[str] | None = None,
    point_forces: Mapping[str, tuple] | None = None,
    coulomb_shape: str = "tanh",
    coulomb_smoothing: float = 0.01,
    rotor_model: str = "armature",
    name: str | None = None,
) -> LagrangianSystem:
    """The :class:`~jaxlag.LagrangianSystem` of a URDF robot (fixed base), parameters defaulting to the file's values.

    Parameters: every moving link's inertial fields (``<link>.m, <link>.com_x, ...`` physical, or
    ``<link>.m, <link>.mx, ...`` standard: see :mod:`jaxlag.bodies.inertia`), then the joint extras
    chosen by ``damping``/``coulomb``/``rotor_inertia``/``stiffness``/``offset``. Each of these is
    ``"file"`` (default: the joints for which the file gives a value, e.g. ``<dynamics damping=...>``),
    ``True`` (every movable joint, the file's value or 0), ``False`` (none), a list of joint names (the
    file's value or 0) or ``{joint: value}``. For ``rotor_inertia`` a value may be ``(inertia,
    gear_ratio)`` and for ``stiffness`` ``(stiffness, rest)``. Links fixed to the world carry no
    parameters. The energies, smoothing and rotor models are described in :mod:`jaxlag.bodies.tree`.

    Args:
        source: a path to a ``.urdf`` file, or the XML text.
        parametrization: ``"physical"`` (inertia about the COM) or ``"standard"`` (first moments and
            inertia about the link frame; the dynamics are linear in these).
        gravity: gravity in world axes (default ``(0, 0, −9.81)``; planar ``(0, −9.81)``), a constant.
        fixed_base: must be ``True`` (the root link is fixed to the world).
        planar: read the robot as a planar tree (see :func:`read_urdf`).
        damping: which joints get ``<joint>.damping`` (viscous friction), see above.
        coulomb: which joints get ``<joint>.coulomb`` (smoothed Coulomb friction; default from
            ``<dynamics friction>``).
        rotor_inertia: which joints get ``<joint>.rotor_inertia`` (value or ``(value, gear_ratio)``).
        stiffness: which joints get ``<joint>.stiffness`` (value or ``(value, rest)``).
        offset: which joints get ``<joint>.offset`` (constant torque offset).
        actuated: joints with a torque input ``tau_<joint>`` (default: every coordinate).
        point_forces: ``{name: (link, point in the link frame)}``: world-frame force inputs
            ``name.fx, name.fy, name.fz``.
        coulomb_shape: ``"tanh"`` (default) or ``"atan"``: the smoothed sign ``s(w/ε)``.
        coulomb_smoothing: ε > 0 of the smoothed sign (default 0.01).
        rotor_model: ``"armature"`` (default, ``½ N² I_r w²``) or ``"on_parent"``.
        name: the system's name (default: the robot's name).

    Returns:
        The system; its ``metadata["bodies"]`` holds the tree and the options, for :func:`to_urdf`.

    Raises:
        ValueError: as :func:`read_urdf`, and for option values that name unknown or fixed joints or are
            not of the forms above.
        TypeError: ``source`` is neither a path nor text.

    Example:
        >>> import jax.numpy as jnp
        >>> from jaxlag.bodies import from_urdf
        >>> urdf = '''<robot name="pendulum"><link name="world"/>
        ...   <link name="rod"><inertial><mass value="2"/><origin xyz="0 0 -0.5"/>
        ...     <inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial></link>
        ...   <joint name="hinge" type="revolute"><parent link="world"/><child link="rod"/>
        ...     <axis xyz="0 1 0"/><dynamics damping="0.1"/></joint></robot>'''
        >>> pend = from_urdf(urdf)
        >>> pend.parameter_names[-1], pend.inputs
        ('hinge.damping', ('tau_hinge',))
        >>> M = pend.mass_matrix(jnp.zeros(1), jnp.zeros(1), pend.defaults)
        >>> float(M[0, 0])  # m l^2
        0.5
    """
    text, where = _text(source)
    tree = read_urdf(text, fixed_base=fixed_base, planar=planar)
    changes: dict[str, dict] = {j.name: {} for j in tree.joints if j.movable}
    for opt, fld in ((damping, "damping"), (coulomb, "coulomb"), (offset, "offset")):
        for j, v in _choose(opt, tree, fld, fld).items():
            changes[j][fld] = v
    for opt, fld, second in ((rotor_inertia, "rotor_inertia", "gear_ratio"), (stiffness, "stiffness", "rest")):
        for j, v in _choose(opt, tree, fld, fld).items():
            if isinstance(v, (tuple, list)):
                if len(v) != 2:
                    raise ValueError(f"{fld}[{j!r}] must be a value or ({fld}, {second}), got {v!r}")
                changes[j][fld], changes[j][second] = v
            else:
                changes[j][fld] = v
    for j, kw in changes.items():
        tree = tree.replace_joint(j, **kw)
    return tree.system(
        parametrization=parametrization,
        gravity=gravity,
        actuated=actuated,
        point_forces=point_forces,
        coulomb_shape=coulomb_shape,
        coulomb_smoothing=coulomb_smoothing,
        rotor_model=rotor_model,
        name=name,
    )


def _fmt(v) -> str:
    return repr(float(v))


def _fmts(vs) -> str:
    return " ".join(_fmt(v) for v in vs)


def _write_inertial(link: ET.Element, body: Body, planar: bool) -> None:
    inertial = link.find("inertial")
    if inertial is None:
        inertial = ET.SubElement(link, "inertial")
    origin = inertial.find("origin")
    if origin is None:
        origin = ET.SubElement(inertial, "origin")
    mass = inertial.find("mass")
    if mass is None:
        mass = ET.SubElement(inertial, "mass")
    iel = inertial.find("inertia")
    if iel is None:
        iel = ET.SubElement(inertial, "inertia", {k: "0.0" for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")})
    mass.set("value", _fmt(body.mass))
    if planar:  # only what planar motion depends on; z and the other components stay as they were
        z = (origin.get("xyz") or "0 0 0").split()[2:3] or ["0.0"]
        origin.set("xyz", f"{_fmts(body.com)} {z[0]}")
        iel.set("izz", _fmt(body.inertia[0]))
        return
    origin.set("xyz", _fmts(body.com))
    origin.set("rpy", "0.0 0.0 0.0")
    for k, v in zip(("ixx", "ixy", "ixz", "iyy", "iyz", "izz"), body.inertia, strict=True):
        iel.set(k, _fmt(v))


def _write_tree(tree: Tree) -> ET.Element:
    """A URDF of ``tree`` from scratch (planar trees as spatial ones in the x-y plane)."""
    planar = tree.planar
    root = ET.Element("robot", {"name": tree.name})
    # a root that is no body (e.g. "world") stays undeclared, as the tree has it (MuJoCo wants it declared)
    for b in tree.bodies:
        link = ET.SubElement(root, "link", {"name": b.name})
        inertial = ET.SubElement(link, "inertial")
        com = (*b.com, 0.0) if planar else b.com
        ET.SubElement(inertial, "origin", {"xyz": _fmts(com), "rpy": "0.0 0.0 0.0"})
        ET.SubElement(inertial, "mass", {"value": _fmt(b.mass)})
        if planar:
            vals = (0.0, 0.0, 0.0, 0.0, 0.0, b.inertia[0])
        else:
            vals = b.inertia
        ET.SubElement(
            inertial,
            "inertia",
            {k: _fmt(v) for k, v in zip(("ixx", "ixy", "ixz", "iyy", "iyz", "izz"), vals, strict=True)},
        )
    for j in tree.joints:
        el = ET.SubElement(root, "joint", {"name": j.name, "type": j.type})
        xyz = (*j.xyz, 0.0) if planar else j.xyz
        rpy = (0.0, 0.0, j.rpy[0]) if planar else j.rpy
        ET.SubElement(el, "origin", {"xyz": _fmts(xyz), "rpy": _fmts(rpy)})
        ET.SubElement(el, "parent", {"link": j.parent})
        ET.SubElement(el, "child", {"link": j.child})
        if j.type != "fixed":
            axis = (*j.axis, 0.0) if planar and j.type == "prismatic" else j.axis
            ET.SubElement(el, "axis", {"xyz": _fmts(axis)})
        if j.limit is not None:
            ET.SubElement(
                el,
                "limit",
                {
                    k: _fmt(v)
                    for k, v in zip(("lower", "upper", "effort", "velocity"), j.limit, strict=True)
                    if v is not None
                },
            )
        if j.damping is not None or j.coulomb is not None:
            dyn = {}
            if j.damping is not None:
                dyn["damping"] = _fmt(j.damping)
            if j.coulomb is not None:
                dyn["friction"] = _fmt(j.coulomb)
            ET.SubElement(el, "dynamics", dyn)
        if j.mimic is not None:
            ET.SubElement(
                el, "mimic", {"joint": j.mimic[0], "multiplier": _fmt(j.mimic[1]), "offset": _fmt(j.mimic[2])}
            )
    return root


def _write_extras(root: ET.Element, tree: Tree) -> None:
    for ext in root.findall("jaxlag"):
        root.remove(ext)
    rows = []
    for j in tree.joints:
        attrs = {}
        if j.rotor_inertia is not None:
            attrs["rotor_inertia"] = _fmt(j.rotor_inertia)
        if j.gear_ratio != 1.0:
            attrs["gear_ratio"] = _fmt(j.gear_ratio)
        if j.stiffness is not None:
            attrs["stiffness"] = _fmt(j.stiffness)
        if j.rest != 0.0:
            attrs["rest"] = _fmt(j.rest)
        if j.offset is not None:
            attrs["offset"] = _fmt(j.offset)
        if attrs:
            rows.append({"name": j.name, **attrs})
    if rows:
        ext = ET.SubElement(root, "jaxlag")
        for r in rows:
            ET.SubElement(ext, "joint_extras", r)


def to_urdf(system_or_tree, params: Mapping[str, float] | None = None, template=None, *, path=None) -> str:
    """Write a tree's values (e.g. identified parameters) into a copy of a URDF.

    Args:
        system_or_tree: a system made by :func:`from_urdf` or :meth:`Tree.system` (its
            ``metadata["bodies"]`` holds the tree and the parametrisation), or a :class:`Tree`.
        params: parameter values by name (any subset of the system's parameters, in its
            parametrisation; for a tree, physical names). Default: the system's defaults.
        template: the URDF (path or text) to write into (a copy; links and joints whose values did not
            change are left as they are). Default: a URDF written from the tree alone.
        path: if given, the URDF is also written to this file.

    Returns:
        The URDF text.

    Raises:
        ValueError: ``params`` names no parameter of the system; the template's robot does not have the
            tree's links and joints; ``system_or_tree`` was not made by :mod:`jaxlag.bodies`.
        TypeError: ``system_or_tree`` is neither a system nor a tree.

    Example:
        >>> from jaxlag.bodies import from_urdf, to_urdf
        >>> urdf = '''<robot name="pendulum"><link name="world"/>
        ...   <link name="rod"><inertial><mass value="2"/><origin xyz="0 0 -0.5"/>
        ...     <inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial></link>
        ...   <joint name="hinge" type="revolute"><parent link="world"/><child link="rod"/>
        ...     <axis xyz="0 1 0"/></joint></robot>'''
        >>> pend = from_urdf(urdf)
        >>> out = to_urdf(pend, {"rod.m": 2.5}, urdf)
        >>> from_urdf(out).defaults["rod.m"], from_urdf(to_urdf(pend, template=urdf)) == pend
        (2.5, True)
    """
    if isinstance(system_or_tree, Tree):
        tree, parametrization = system_or_tree, "physical"
        if params is None:
            params = {}
    elif isinstance(system_or_tree, LagrangianSystem):
        meta = system_or_tree.metadata.get("bodies")
        if not isinstance(meta, Mapping) or "tree" not in meta:
            raise ValueError(
                f"to_urdf: system {system_or_tree.name!r} was not made by jaxlag.bodies (from_urdf or Tree.system), "
                "so it holds no tree to write"
            )
        tree, parametrization = Tree.from_data(meta["tree"]), meta["parametrization"]
        if params is None:
            params = system_or_tree.defaults
        unknown = [k for k in params if k not in system_or_tree.parameter_names]
        if unknown:
            raise ValueError(
                f"to_urdf: {unknown} are no parameters of {system_or_tree.name!r}; its parameters are "
                f"{list(system_or_tree.parameter_names)}"
            )
    else:
        raise TypeError(
            f"to_urdf takes a LagrangianSystem made by jaxlag.bodies or a Tree, got {type(system_or_tree).__name__}"
        )
    new = tree.with_params(params, parametrization)
    if template is None:
        root = _write_tree(new)
    else:
        text, where = _text(template)
        root = copy.deepcopy(_parse(text, where))
        old = read_urdf(text, planar=new.planar)
        links = {el.get("name"): el for el in root.findall("link")}
        joints = {el.get("name"): el for el in root.findall("joint")}
        missing = [b.name for b in new.bodies if b.name not in links] + [
            j.name for j in new.joints if j.name not in joints
        ]
        if missing:
            raise ValueError(f"to_urdf: the template {where} has no links/joints {missing} of the tree")
        for b in new.bodies:
            if b != old.body(b.name):
                _write_inertial(links[b.name], b, new.planar)
        for j in new.joints:
            o = old.joint(j.name)
            if (j.damping, j.coulomb) != (o.damping, o.coulomb):
                el = joints[j.name]
                dyn = el.find("dynamics")
                if dyn is None:
                    dyn = ET.SubElement(el, "dynamics")
                for attr, v in (("damping", j.damping), ("friction", j.coulomb)):
                    if v is None:
                        dyn.attrib.pop(attr, None)
                    else:
                        dyn.set(attr, _fmt(v))
        if any(
            getattr(new.joint(j.name), k) != getattr(old.joint(j.name), k)
            for j in new.joints
            for k in (*EXTRAS[2:], "gear_ratio", "rest")
        ):
            _write_extras(root, new)
    if template is None:
        _write_extras(root, new)
    ET.indent(root)
    text = ET.tostring(root, encoding="unicode") + "\n"
    if path is not None:
        Path(path).write_text(text, encoding="utf-8")
    return text
