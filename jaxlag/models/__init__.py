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
========================  =====================  ====================  ==============================

Real rigs (``data/`` holds the measured records; see ``examples/`` and notebook 04):
``dfki_double_pendulum.dfki_double_pendulum()`` (DFKI acrobot/pendubot, relative elbow angle, rotor inertia, friction,
measured torques as inputs), ``multiarm.multiarm(n_arms)`` (MultiArm free-swinging arm chain, θ = 0 upright),
``silverbox.silverbox()`` (Duffing oscillator of the Silverbox benchmark, mass fixed at 1).

Keyword arguments override defaults, e.g. ``cart_pendulum(l=1.0)``.
"""

# the real-rig modules keep their module names (they also hold data loaders and published values)
from . import dfki_double_pendulum, multiarm, silverbox  # noqa: E402
from .cart_pendulum import cart_pendulum
from .cart_pole import cart_pole
from .double_pendulum import double_pendulum
from .duffing import duffing
from .pendulum import damped_pendulum

REGISTRY = {
    "cart_pendulum": cart_pendulum,
    "damped_pendulum": damped_pendulum,
    "double_pendulum": double_pendulum,
    "duffing": duffing,
    "cart_pole": cart_pole,
    "dfki_double_pendulum": dfki_double_pendulum.dfki_double_pendulum,
    "multiarm": multiarm.multiarm,
    "silverbox": silverbox.silverbox,
}

__all__ = ["cart_pendulum", "damped_pendulum", "double_pendulum", "duffing", "cart_pole", "dfki_double_pendulum",
           "multiarm", "silverbox", "REGISTRY"]
