"""Ready-made mechanisms. Each factory returns a :class:`~jaxlag.LagrangianSystem` whose
``parameters`` hold the documented defaults, ``units`` the units, and ``metadata`` a default initial
state and (where the model has inputs) a default excitation.

========================  =====================  ====================  ==============================
factory                   coordinates            inputs                parameters (defaults)
========================  =====================  ====================  ==============================
``cart_pendulum()``       x [m], theta [rad]     F1, F2 [N]            m1=1, m2=0.5, k=20, b=0.3, l=0.8, g=9.81
``damped_pendulum()``     theta [rad]            tau [N m]             m=1, l=1, b=0.1, g=9.81
``double_pendulum()``     theta1, theta2 [rad]   tau1, tau2 [N m]      m1=m2=1, l1=l2=1, g=9.81
``duffing()``             x [m]                  u [N]                 m=1, d=0.2, k1=1, k3=0.5
``cart_pole()``           x [m], theta [rad]     F [N]                 mc=1, mp=0.1, l=0.5, g=9.81
``four_bar()``            theta1..3 [rad]        tau [N m]             m1..3=0.5,1,0.8 l0..3=1,0.3,1,0.8 b=0.05 g=9.81
``slider_crank()``        theta, phi [rad], x    tau [N m], F [N]      m1=0.4, m2=0.6, m3=1, r=0.2, l=0.6, c=0.5, g=9.81
========================  =====================  ====================  ==============================

``four_bar`` and ``slider_crank`` are closed loops: three angle-or-position coordinates and two holonomic
constraints (:mod:`jaxlag.constraints`; one degree of freedom), with a consistent ``metadata["q0"]``.

Real rigs (measured records in ``data/``; see ``examples/`` and notebook 04), called the same way:

===================================  ==================  ===========  =========================================
factory                              coordinates         inputs       parameters (defaults)
===================================  ==================  ===========  =========================================
``dfki_double_pendulum()``           q1, q2 [rad]        tau1, tau2   the authors' model_2.0 (14, see below)
``multiarm(n_arms=2)``               theta1..N [rad]     none         the authors' published values
``silverbox()``                      y [V]               u [V]        a=41, b=1.85e5, c=7.5e5, gain=1.95e5, offset=0
===================================  ==================  ===========  =========================================

DFKI acrobot/pendubot: relative elbow angle, rotor inertia, friction, measured torques as inputs; MultiArm:
free-swinging arm chain, θ = 0 upright; Silverbox: Duffing oscillator of the benchmark, mass fixed at 1.
Their loaders and published values live in :mod:`jaxlag.models.rigs` (``rigs.dfki``, ``rigs.multiarm``,
``rigs.silverbox``); the loaders are also here: :func:`load_dfki_run`, :func:`load_dfki_parameters`,
:func:`load_multiarm_segments`, :func:`load_silverbox` (each reads the shipped copy by default, any
record of its kind from a path).

Keyword arguments override defaults, e.g. ``cart_pendulum(l=1.0)``; a keyword that names no parameter of
the model raises ``TypeError`` listing the valid names. :data:`REGISTRY` maps each name to its factory;
every factory is called with keywords only (``multiarm``'s ``n_arms`` has a default), so
``REGISTRY[name]()`` builds every model.
"""

from . import rigs
from .cart_pendulum import cart_pendulum
from .cart_pole import cart_pole
from .double_pendulum import double_pendulum
from .duffing import duffing
from .four_bar import four_bar
from .pendulum import damped_pendulum
from .rigs.dfki import dfki_double_pendulum
from .rigs.dfki import load_parameters as load_dfki_parameters
from .rigs.dfki import load_run as load_dfki_run
from .rigs.multiarm import load_segments as load_multiarm_segments
from .rigs.multiarm import multiarm
from .rigs.silverbox import load as load_silverbox
from .rigs.silverbox import silverbox
from .slider_crank import slider_crank

REGISTRY = {
    "cart_pendulum": cart_pendulum,
    "damped_pendulum": damped_pendulum,
    "double_pendulum": double_pendulum,
    "duffing": duffing,
    "cart_pole": cart_pole,
    "four_bar": four_bar,
    "slider_crank": slider_crank,
    "dfki_double_pendulum": dfki_double_pendulum,
    "multiarm": multiarm,
    "silverbox": silverbox,
}

__all__ = [
    "cart_pendulum",
    "damped_pendulum",
    "double_pendulum",
    "duffing",
    "cart_pole",
    "four_bar",
    "slider_crank",
    "dfki_double_pendulum",
    "multiarm",
    "silverbox",
    "REGISTRY",
    "rigs",
    "load_dfki_run",
    "load_dfki_parameters",
    "load_multiarm_segments",
    "load_silverbox",
]
