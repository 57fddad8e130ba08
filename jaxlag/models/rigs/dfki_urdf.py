"""The DFKI design C.1 double pendulum read from its authors' URDF (:mod:`jaxlag.bodies`), with the rig's drive.

The authors' URDF files (``data/dfki_double_pendulum/urdf/design_C.1_model_{1.0,1.1}__{acrobot,pendubot}.urdf``,
BSD-3-Clause, from ``dfki-ric-underactuated-lab/double_pendulum`` commit ``1e8544e6``) hold ``Link1``,
``Link2`` (inertial blocks), revolute ``Joint1``, ``Joint2`` about x, and a massless ``Weight``. This
module reads one in the *standard* inertial parametrisation (first moments ``mx, my, mz``, inertia about
the joint frame: the torque is linear in them) and adds the rig's drive exactly as
:mod:`jaxlag.models.rigs.dfki` writes it:

* rotor inertias with the gear ratio 6, the rotor of joint 2 sitting on link 1
  (``rotor_model="on_parent"``: ``½ Ir1 (6 q̇1)² + ½ Ir2 (q̇1 − 6 q̇2)²``, so the URDF model has one rotor
  inertia per joint where the hand-written model shares one ``Ir``);
* viscous friction ``Joint<i>.damping`` and Coulomb friction ``Joint<i>.coulomb · atan(100 q̇)``
  (``coulomb_shape="atan"``, ``coulomb_smoothing=0.01``).

What the files say, checked (``tests/test_dfki_urdf.py``)
    * the inertial numbers are the authors' ``model_1.0`` identification (``m1, m2``, ``r1 = 0.2``,
      ``r2``, ``I1``, ``I2``), and model 1.1 differs from 1.0 only by zero ``<dynamics>`` (damping and
      friction), which this module replaces by its own friction parameters; acrobot and pendubot differ
      only in the transmission (which joint is driven), and the records drive both joints, so both
      joints get a torque input and the two variants give the same system;
    * but the URDF writes ``I1``, ``I2`` — which the authors' model defines *about the joint axes* — into
      the ``<inertia>`` slot, which URDF defines *about the centre of mass*. Read as URDF prescribes, the
      links' inertias about their joints are ``I1 + m1 r1²`` (+66 %) and ``I2 + m2 r2²`` (+80 %):
      the file's default dynamics are not model_1.0's. :func:`from_hand_parameters` maps a parameter set
      of the hand-written model to this system's parameters, so both can be compared at equal values;
    * ``Joint2``'s ``rpy="-3.1416 0 0"`` is not exactly −π: link 2's frame is turned by
      :data:`RPY_OFFSET` ≈ −7.3e-6 rad, so this system at ``(q1, q2)`` is the hand-written one at
      ``(q1, q2 + RPY_OFFSET)`` (exactly, as the tests check); :func:`from_hand_parameters` puts link 2's
      centre of mass where the hand-written model has it, which undoes the offset in the energies.
"""

from __future__ import annotations

import math
from pathlib import Path

from .dfki import DATA_DIR

#: the URDF folder (a copy of the authors' files, see data/dfki_double_pendulum/)
URDF_DIR = DATA_DIR / "urdf"
#: ``Joint2``'s roll in the files, −3.1416, minus −π: link 2's frame is turned by this much [rad]
RPY_OFFSET = -3.1416 + math.pi
#: the gear ratio of both drives (the hand-written model's ``gr``)
GEAR = 6.0
#: the drive's joint extras, as :func:`jaxlag.bodies.from_urdf` options
EXTRAS = ("damping", "coulomb", "rotor_inertia")


def urdf_path(model: str = "1.1", variant: str = "acrobot") -> Path:
    """The shipped URDF of design C.1, model ``1.0`` or ``1.1``, variant ``acrobot`` or ``pendubot``.

    Args:
        model: ``"1.0"`` or ``"1.1"``.
        variant: ``"acrobot"`` or ``"pendubot"``.

    Returns:
        The path.

    Raises:
        ValueError: an unknown model or variant.

    Example:
        >>> from jaxlag.models.rigs.dfki_urdf import urdf_path
        >>> urdf_path().name
        'design_C.1_model_1.1__acrobot.urdf'
    """
    if model not in ("1.0", "1.1") or variant not in ("acrobot", "pendubot"):
        raise ValueError(
            f"model must be '1.0' or '1.1' and variant 'acrobot' or 'pendubot'; got {model!r}, {variant!r}"
        )
    return URDF_DIR / f"design_C.1_model_{model}__{variant}.urdf"


def dfki_urdf(source=None, *, rotor_inertia: float = 6.287203962819607e-05, damping=0.0, coulomb=0.0):
    """The DFKI double pendulum from a URDF, standard inertial parameters, with the rig's drive (module docstring).

    Args:
        source: a URDF path or text (default: model 1.1, acrobot; :func:`urdf_path`).
        rotor_inertia: the default of both ``Joint<i>.rotor_inertia`` [kg m²] (the authors' ``Ir``).
        damping, coulomb: defaults of the ``Joint<i>.damping`` [N m s] and ``Joint<i>.coulomb`` [N m]
            parameters (model 1.1's file values are 0).

    Returns:
        The :class:`~jaxlag.LagrangianSystem`: coordinates ``Joint1, Joint2``, inputs ``tau_Joint1,
        tau_Joint2``, parameters ``Link<i>.m, .mx, .my, .mz, .Ixx, ...`` then the drive's.

    Raises:
        ValueError: as :func:`jaxlag.bodies.from_urdf`.

    Example:
        >>> from jaxlag.models.rigs.dfki_urdf import dfki_urdf
        >>> s = dfki_urdf()
        >>> s.coordinates, s.parameter_names[-1]
        (('Joint1', 'Joint2'), 'Joint2.rotor_inertia')
    """
    from ...bodies import from_urdf

    joints = ("Joint1", "Joint2")
    return from_urdf(
        urdf_path() if source is None else source,
        parametrization="standard",
        damping={j: float(damping) for j in joints},
        coulomb={j: float(coulomb) for j in joints},
        rotor_inertia={"Joint1": (float(rotor_inertia), GEAR), "Joint2": (float(rotor_inertia), -GEAR)},
        stiffness=False,
        offset=False,
        coulomb_shape="atan",
        coulomb_smoothing=0.01,
        rotor_model="on_parent",
        name="dfki_urdf",
    )


def from_hand_parameters(p, system=None) -> dict[str, float]:
    """This system's parameters for a parameter set of the hand-written :func:`~jaxlag.models.dfki_double_pendulum`.

    Link ``i``'s centre of mass on its axis at ``r_i`` from the joint (link 1 down its ``−z``, link 2 up its
    flipped ``+z``), ``Ixx`` about the joint = the hand-written ``I_i``; both rotors ``Ir``; ``b_i``, ``cf_i``
    as damping and Coulomb friction. The other inertial entries (``Iyy, Izz, Ixy, ...``, ``mx``) do not act
    in the plane of motion and keep ``system``'s defaults. Link 2's centre of mass is turned by
    ``−RPY_OFFSET`` in its frame, so the energies equal the hand-written model's at the same ``(q1, q2)``.

    Args:
        p: ``m1, m2, r1, r2, I1, I2, Ir, b1, b2, cf1, cf2`` (e.g. ``dfki.PUBLISHED["model_1.0"]``).
        system: the system whose other parameters to keep (default :func:`dfki_urdf`).

    Returns:
        ``{name: value}`` for every parameter of the system.

    Raises:
        KeyError: ``p`` lacks one of the names above.

    Example:
        >>> from jaxlag.models.rigs import dfki
        >>> from jaxlag.models.rigs.dfki_urdf import from_hand_parameters
        >>> v = from_hand_parameters(dfki.PUBLISHED["model_1.0"])
        >>> round(v["Link1.Ixx"], 6), round(v["Link1.mz"], 6)
        (0.031887, -0.104692)
    """
    s = dfki_urdf() if system is None else system
    out = dict(s.defaults)
    c, sn = math.cos(RPY_OFFSET), math.sin(RPY_OFFSET)
    out.update(
        {
            "Link1.m": p["m1"],
            "Link1.my": 0.0,
            "Link1.mz": -p["m1"] * p["r1"],
            "Link1.Ixx": p["I1"],
            "Link2.m": p["m2"],
            # link 2's frame is turned by RPY_OFFSET about x: put the COM at (0, 0, r2) of the exact −π frame
            "Link2.my": p["m2"] * p["r2"] * sn,
            "Link2.mz": p["m2"] * p["r2"] * c,
            "Link2.Ixx": p["I2"],
            "Joint1.rotor_inertia": p["Ir"],
            "Joint2.rotor_inertia": p["Ir"],
            "Joint1.damping": p["b1"],
            "Joint2.damping": p["b2"],
            "Joint1.coulomb": p["cf1"],
            "Joint2.coulomb": p["cf2"],
        }
    )
    return out
