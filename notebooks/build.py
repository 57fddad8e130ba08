"""Build the jaxlag notebooks: write them from the sources below, execute them, store them with outputs.

Usage (from the repository root or anywhere)::

    python notebooks/build.py                 # all notebooks
    python notebooks/build.py 02              # one notebook, by name or unique prefix
    python notebooks/build.py --no-execute    # write the sources only (no outputs)

The cells of every notebook are defined in this file (``NOTEBOOKS``); the ``.ipynb`` files are generated
from them, so edit here and rebuild rather than editing the ``.ipynb``. Each notebook is executed with
nbclient (kernel ``python3``, working directory ``notebooks/``, a time limit per notebook) and written
back atomically (temporary file + ``os.replace``), so a failed build never leaves a half-written notebook.
``tests/test_notebooks.py`` re-executes the stored notebooks and checks that they match these sources.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent
KERNEL = "python3"
TIMEOUT_S = 600          # per notebook (each is meant to run in well under 2 minutes)


def md(text: str) -> tuple[str, str]:
    return ("markdown", text.strip("\n"))


def code(text: str) -> tuple[str, str]:
    return ("code", text.strip("\n"))


# =====================================================================================================
# 01 — the cart and pendulum by the Lagrange method
# =====================================================================================================
NB01 = [
    md(r"""
# Cart and pendulum by the Lagrange method

*After the MIT 2.003 recitation "Cart and Pendulum, Lagrange Method".*

A cart of mass $m_1$ rolls on a horizontal track. It is tied to the wall by a spring $k$ and a dashpot
$b$. A uniform slender rod of mass $m_2$ and length $l$ hangs from a frictionless pin on the cart. A
horizontal force $F_1$ pushes the cart and a horizontal force $F_2$ acts at the tip of the rod.

Two generalized coordinates describe the configuration: the cart position $x$ (m, spring relaxed at
$x=0$) and the rod angle $\theta$ (rad, from hanging straight down). In this notebook we

1. write the energies $T$, $V$ and the Rayleigh dissipation $D$ as plain JAX functions,
2. let automatic differentiation produce the equations of motion $M(q)\,\ddot q = f(q,\dot q,t)$,
3. compare them, term by term, with the derivation by hand — including the generalized forces from
   virtual work and their units,
4. simulate, and check the energy balance: conserved without damping, and with damping the energy lost
   equals the work dissipated in the dashpot, $\int b\,\dot x^2\,dt$.
"""),
    code(r"""
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import jaxlag          # importing jaxlag switches on float64 in JAX

plt.rcParams.update({"figure.dpi": 100, "axes.grid": True, "grid.alpha": 0.3})
params = {"m1": 1.0, "m2": 0.5, "k": 20.0, "b": 0.3, "l": 0.8, "g": 9.81}
units = {"m1": "kg", "m2": "kg", "k": "N/m", "b": "N s/m", "l": "m", "g": "m/s^2",
         "x": "m", "theta": "rad", "F1": "N", "F2": "N"}
"""),
    md(r"""
## 1. Kinematics and energies

The rod's centre of mass $G$ sits half way down the rod,

$$ r_G = \begin{pmatrix} x + \tfrac{l}{2}\sin\theta \\ -\tfrac{l}{2}\cos\theta \end{pmatrix}, \qquad
   v_G = \dot r_G = \begin{pmatrix} \dot x + \tfrac{l}{2}\dot\theta\cos\theta \\
   \tfrac{l}{2}\dot\theta\sin\theta \end{pmatrix}. $$

The kinetic energy is the cart's translation, the rod's translation of $G$ and its rotation about $G$
($I_G = m_2 l^2/12$ for a uniform slender rod); the potential energy is the spring plus the rod's
weight; the dashpot enters through the Rayleigh dissipation function:

$$ T = \tfrac12 m_1\dot x^2 + \tfrac12 m_2\, v_G\!\cdot v_G + \tfrac12\,\tfrac{m_2 l^2}{12}\,\dot\theta^2, \qquad
   V = \tfrac12 k x^2 + m_2 g\,\tfrac{l}{2}\,(1-\cos\theta), \qquad
   D = \tfrac12 b\,\dot x^2 . $$

These three lines are the whole model. In JAX they read exactly the same:
"""),
    code(r"""
def kinetic(q, qd, p):
    x, th = q
    xd, thd = qd
    vG = jnp.stack([xd + 0.5 * p["l"] * thd * jnp.cos(th), 0.5 * p["l"] * thd * jnp.sin(th)])
    return 0.5 * p["m1"] * xd**2 + 0.5 * p["m2"] * vG @ vG + 0.5 * p["m2"] * p["l"] ** 2 / 12 * thd**2


def potential(q, p):
    return 0.5 * p["k"] * q[0] ** 2 + p["m2"] * p["g"] * 0.5 * p["l"] * (1 - jnp.cos(q[1]))


def dissipation(q, qd, p):
    return 0.5 * p["b"] * qd[0] ** 2
"""),
    md(r"""
The applied forces are given where they act: $F_1$ at the cart, $r_1 = (x, 0)$, and $F_2$ at the rod's
tip, $r_{tip} = (x + l\sin\theta,\ -l\cos\theta)$, both horizontal. A `jaxlag.PointForce` holds a point
$r(q)$ and a force $F(t, q, \dot q, u)$; jaxlag turns it into generalized forces by virtual work,
$Q = (\partial r/\partial q)^{\mathsf T} F$ (section 3).
"""),
    code(r"""
def cart_point(q, p):
    return jnp.stack([q[0], jnp.zeros_like(q[0])])


def tip_point(q, p):
    return jnp.stack([q[0] + p["l"] * jnp.sin(q[1]), -p["l"] * jnp.cos(q[1])])


def horizontal(channel):
    # a horizontal force whose magnitude is input channel `channel` (u = [F1, F2])
    return lambda t, q, qd, p, u: jnp.stack([u[channel], jnp.zeros_like(u[channel])])


system = jaxlag.LagrangianSystem(
    kinetic=kinetic, potential=potential, dissipation=dissipation,
    forces=[jaxlag.PointForce(point=cart_point, force=horizontal(0), name="F1 at the cart"),
            jaxlag.PointForce(point=tip_point, force=horizontal(1), name="F2 at the rod tip")],
    coordinates=("x", "theta"), inputs=("F1", "F2"), parameters=params, units=units,
    name="cart and pendulum")
system
"""),
    code(r"""
# the mechanism in one configuration (drawn from the same point functions the model uses)
q_show = jnp.array([0.25, 0.6])
cart_xy, tip_xy = np.asarray(cart_point(q_show, params)), np.asarray(tip_point(q_show, params))
G_xy = 0.5 * (cart_xy + tip_xy)
fig, ax = plt.subplots(figsize=(7, 3.6))
ax.add_patch(plt.Rectangle((cart_xy[0] - 0.15, -0.05), 0.3, 0.12, fc="#cfd8e3", ec="k", label="cart $m_1$"))
zig = np.linspace(-0.6, cart_xy[0] - 0.15, 26)
ax.plot(zig, 0.035 + 0.02 * np.r_[0, (-1) ** np.arange(24), 0], "g-", label="spring $k$")
ax.plot([-0.6, cart_xy[0] - 0.15], [-0.02, -0.02], "m-", lw=3, alpha=0.6, label="dashpot $b$")
ax.plot([cart_xy[0], tip_xy[0]], [cart_xy[1], tip_xy[1]], "-", color="#8c564b", lw=5, label="rod $m_2$, length $l$")
ax.plot(*G_xy, "ko", ms=6, label="centre of mass $G$")
ax.annotate("", xy=(cart_xy[0] + 0.15, 0.13), xytext=(cart_xy[0] - 0.15, 0.13),
            arrowprops={"arrowstyle": "-|>", "color": "C0", "lw": 2})
ax.annotate("", xy=(tip_xy[0] + 0.3, tip_xy[1]), xytext=tip_xy,
            arrowprops={"arrowstyle": "-|>", "color": "C3", "lw": 2})
ax.plot([], [], "-", color="C0", lw=2, label="$F_1$ on the cart")
ax.plot([], [], "-", color="C3", lw=2, label="$F_2$ at the tip")
ax.plot([cart_xy[0], cart_xy[0]], [0, -0.75], "k:", lw=1)
ax.axvline(-0.6, color="k", lw=3)
ax.set(xlim=(-0.7, 1.2), ylim=(-0.8, 0.22), aspect="equal", xlabel="horizontal position [m]",
       ylabel="vertical position [m]", title=r"configuration $x = 0.25$ m, $\theta = 0.6$ rad")
ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=9)
plt.show()
"""),
    md(r"""
## 2. Lagrange's equations by hand, and by autodiff

Lagrange's equations with non-conservative generalized forces $Q_j$ are

$$ \frac{d}{dt}\frac{\partial L}{\partial \dot q_j} - \frac{\partial L}{\partial q_j} = Q_j ,
   \qquad L = T - V . $$

**By hand.** Expanding $v_G\cdot v_G$ gives
$$ T = \tfrac12(m_1+m_2)\,\dot x^2 + \tfrac12 m_2 l\,\dot x\dot\theta\cos\theta
       + \tfrac12\,\tfrac{m_2 l^2}{3}\,\dot\theta^2 $$
(the $m_2 l^2/3$ is the parallel-axis theorem: $m_2l^2/12 + m_2 (l/2)^2$). Then, coordinate by coordinate:

$$ \begin{aligned}
x:\quad & \frac{\partial L}{\partial \dot x} = (m_1+m_2)\dot x + m_2\tfrac{l}{2}\dot\theta\cos\theta, \qquad
          \frac{\partial L}{\partial x} = -kx, \\
        & \frac{d}{dt}\frac{\partial L}{\partial \dot x} = (m_1+m_2)\ddot x
          + m_2\tfrac{l}{2}\left(\ddot\theta\cos\theta - \dot\theta^2\sin\theta\right), \\[4pt]
\theta:\quad & \frac{\partial L}{\partial \dot \theta} = m_2\tfrac{l}{2}\dot x\cos\theta + \tfrac{m_2l^2}{3}\dot\theta,
          \qquad \frac{\partial L}{\partial \theta} = -m_2\tfrac{l}{2}\dot x\dot\theta\sin\theta
          - m_2 g\tfrac{l}{2}\sin\theta, \\
        & \frac{d}{dt}\frac{\partial L}{\partial \dot \theta} = m_2\tfrac{l}{2}
          \left(\ddot x\cos\theta - \dot x\dot\theta\sin\theta\right) + \tfrac{m_2l^2}{3}\ddot\theta .
\end{aligned} $$

In the $\theta$ equation the two $\dot x\dot\theta\sin\theta$ terms cancel. The equations of motion:

$$ (m_1+m_2)\,\ddot x + m_2\tfrac{l}{2}\left(\ddot\theta\cos\theta - \dot\theta^2\sin\theta\right) + k x = Q_x $$
$$ \tfrac{m_2 l^2}{3}\,\ddot\theta + m_2\tfrac{l}{2}\,\ddot x\cos\theta + m_2 g\tfrac{l}{2}\sin\theta = Q_\theta $$

or, in the form $M(q)\,\ddot q = f$,

$$ \underbrace{\begin{pmatrix} m_1+m_2 & m_2\tfrac{l}{2}\cos\theta \\
                               m_2\tfrac{l}{2}\cos\theta & \tfrac{m_2l^2}{3}\end{pmatrix}}_{M(q)}
   \begin{pmatrix}\ddot x\\ \ddot\theta\end{pmatrix} =
   \underbrace{\begin{pmatrix} Q_x - kx + m_2\tfrac{l}{2}\dot\theta^2\sin\theta \\
                               Q_\theta - m_2 g\tfrac{l}{2}\sin\theta \end{pmatrix}}_{f}. $$

The off-diagonal $m_2\frac{l}{2}\cos\theta$ couples the cart and the rod: pushing the cart swings the rod
and vice versa. $m_2\frac{l}{2}\dot\theta^2\sin\theta$ is the Coriolis-like (centripetal) term: the
horizontal component of the centripetal force of $G$ moving on its circle, which pulls the cart.

**By autodiff.** jaxlag computes the same objects from $L$ alone:
$M = \partial^2 L/\partial\dot q^2$ and
$f = \partial L/\partial q - (\partial^2 L/\partial \dot q\,\partial q)\,\dot q + Q$
(`system.mass_matrix`, `system.forcing`). Here is the hand result, typed in for comparison:
"""),
    code(r"""
def M_hand(q, p):
    c = np.cos(q[..., 1])
    M = np.empty(q.shape[:-1] + (2, 2))
    M[..., 0, 0] = p["m1"] + p["m2"]
    M[..., 0, 1] = M[..., 1, 0] = p["m2"] * p["l"] / 2 * c
    M[..., 1, 1] = p["m2"] * p["l"] ** 2 / 3
    return M


def Q_hand(q, qd, p, u):          # from virtual work, section 3
    return np.stack([u[..., 0] - p["b"] * qd[..., 0] + u[..., 1], u[..., 1] * p["l"] * np.cos(q[..., 1])], axis=-1)


def f_hand(q, qd, p, u):
    x, th, thd = q[..., 0], q[..., 1], qd[..., 1]
    Q = Q_hand(q, qd, p, u)
    return np.stack([Q[..., 0] - p["k"] * x + p["m2"] * p["l"] / 2 * thd**2 * np.sin(th),
                     Q[..., 1] - p["m2"] * p["g"] * p["l"] / 2 * np.sin(th)], axis=-1)


mass_matrix, forcing = jax.jit(system.mass_matrix), jax.jit(system.forcing)   # compile once, call often
q, qd, u = np.array([0.12, 0.7]), np.array([-0.4, 1.9]), np.array([1.5, -0.8])
print("M(q) by autodiff:\n", np.asarray(mass_matrix(q, qd, params)))
print("M(q) by hand:\n", M_hand(q, params))
"""),
    md(r"""
**Term by term.** Every term of $f$ belongs to one physical effect. Switch all effects off
($k = b = g = 0$, no inputs) and the only thing left is the centripetal term; switch them on one at a time
and the change in the autodiff forcing is that effect's term:
"""),
    code(r"""
off = dict(params, k=0.0, b=0.0, g=0.0)
no_u = np.zeros(2)


def f_auto(p, u=no_u):
    return np.asarray(forcing(0.0, q, qd, p, u))


x_, th_, xd_, thd_ = *q, *qd
m2, l = params["m2"], params["l"]
terms = [
    ("centripetal  m2 (l/2) θ̇² sin θ", f_auto(off), [m2 * l / 2 * thd_**2 * np.sin(th_), 0.0]),
    ("spring       -k x", f_auto(dict(off, k=params["k"])) - f_auto(off), [-params["k"] * x_, 0.0]),
    ("gravity      -m2 g (l/2) sin θ", f_auto(dict(off, g=params["g"])) - f_auto(off),
     [0.0, -m2 * params["g"] * l / 2 * np.sin(th_)]),
    ("dashpot      -b ẋ", f_auto(dict(off, b=params["b"])) - f_auto(off), [-params["b"] * xd_, 0.0]),
    ("F1 on cart   (F1, 0)", f_auto(off, np.array([u[0], 0.0])) - f_auto(off), [u[0], 0.0]),
    ("F2 at tip    (F2, F2 l cos θ)", f_auto(off, np.array([0.0, u[1]])) - f_auto(off),
     [u[1], u[1] * l * np.cos(th_)]),
]
print(f"{'term':34s} {'autodiff: x row':>16s} {'θ row':>10s} {'hand: x row':>13s} {'θ row':>10s}")
for name, auto, hand in terms:
    auto = auto + 0.0                         # print -0.0 as 0.0
    print(f"{name:34s} {auto[0]:16.8f} {auto[1]:10.6f} {hand[0]:13.8f} {hand[1]:10.6f}")
total = f_auto(params, u)
print(f"{'sum = f (all effects on)':34s} {total[0]:16.8f} {total[1]:10.6f} "
      f"{f_hand(q, qd, params, u)[0]:13.8f} {f_hand(q, qd, params, u)[1]:10.6f}")
"""),
    md(r"""
**At random states.** One state proves little. Draw 2000 random states, velocities, inputs *and*
parameter sets, evaluate the autodiff $M$ and $f$ with `jax.vmap`, and compare with the hand formulas:
"""),
    code(r"""
rng = np.random.default_rng(0)
n = 2000
Q_ = np.stack([rng.uniform(-1, 1, n), rng.uniform(-np.pi, np.pi, n)], axis=1)
QD = rng.uniform(-3, 3, (n, 2))
U = rng.uniform(-5, 5, (n, 2))
P = {name: rng.uniform(0.5, 2.0, n) * value for name, value in params.items()}

M_ad = np.asarray(jax.jit(jax.vmap(system.mass_matrix))(Q_, QD, P))
f_ad = np.asarray(jax.jit(jax.vmap(system.forcing, in_axes=(None, 0, 0, 0, 0)))(0.0, Q_, QD, P, U))


def max_rel_diff(a, b):
    # per state: largest entry difference relative to the largest entry; then the worst state
    axes = tuple(range(1, a.ndim))
    return float(np.max(np.max(np.abs(a - b), axis=axes) / np.max(np.abs(b), axis=axes)))


print(f"max relative difference, mass matrix M: {max_rel_diff(M_ad, M_hand(Q_, P)):.2e}")
print(f"max relative difference, forcing f:     {max_rel_diff(f_ad, f_hand(Q_, QD, P, U)):.2e}")
"""),
    md(r"""
Both agree to rounding ($10^{-16}$–$10^{-15}$): autodiff reproduces the hand derivation, Coriolis-like and
coupling terms included. (The library's ready-made model `jaxlag.models.cart_pendulum()` is the same
system.)

## 3. Generalized forces by virtual work, and their units

A force $F_j$ acting at a point $r_j(q)$ does virtual work $\delta W = F_j\cdot\delta r_j =
F_j\cdot\frac{\partial r_j}{\partial q}\,\delta q$, so it contributes $Q = (\partial r_j/\partial q)^{\mathsf T} F_j$.
For the rod tip

$$ \frac{\partial r_{tip}}{\partial q} = \begin{pmatrix} 1 & l\cos\theta \\ 0 & l\sin\theta \end{pmatrix}
   \quad\text{(columns: } \partial/\partial x \text{ dimensionless},\ \partial/\partial\theta \text{ in m/rad)}, $$

so with $F_2 = (F_2, 0)$: $Q^{(2)} = (F_2,\ F_2\,l\cos\theta)$. The cart force gives $Q^{(1)} = (F_1, 0)$,
and the dashpot, through $-\partial D/\partial\dot q$, gives $(-b\dot x, 0)$. In total

$$ Q_x = F_1 - b\dot x + F_2 \ \ [\mathrm{N}], \qquad Q_\theta = F_2\, l\cos\theta \ \ [\mathrm{N\,m}]. $$

$Q_x\,\delta x$ and $Q_\theta\,\delta\theta$ are both work (J): since $\theta$ is an angle (rad,
dimensionless), $Q_\theta$ must be a torque. The autodiff Jacobian and generalized forces:
"""),
    code(r"""
gen_forces, tip_jacobian = jax.jit(system.generalized_forces_at), jax.jit(jax.jacfwd(tip_point))
J_tip = np.asarray(tip_jacobian(q, params))
print("∂r_tip/∂q by autodiff:\n", J_tip)
print("by hand [[1, l cos θ], [0, l sin θ]]:\n", np.array([[1, l * np.cos(th_)], [0, l * np.sin(th_)]]))
Q_ad = np.asarray(gen_forces(0.0, q, qd, params, u))
print("Q by autodiff:", Q_ad, "  by hand:", Q_hand(q, qd, params, u))

# virtual work: Q·δq equals the work of the forces on the point displacements, for any δq
dq = rng.standard_normal(2)
J_cart = np.asarray(jax.jacfwd(cart_point)(jnp.asarray(q), params))
work = u[0] * (J_cart @ dq)[0] + u[1] * (J_tip @ dq)[0] - params["b"] * xd_ * dq[0]
print(f"Q·δq = {Q_ad @ dq:.12f} J,  Σ F·δr = {work:.12f} J")
"""),
    md(r"""
**Units, checked by the computer.** Change the units of mass, length and time — every quantity of
dimension $\mathrm{M}^a\mathrm{L}^b\mathrm{T}^c$ is multiplied by $\mu^a\lambda^b\tau^c$ — and evaluate the
same autodiff functions again. A result scales by its own dimension, so the exponents can be read off
from the ratios. ($\theta$ is dimensionless, $\dot\theta$ is $\mathrm{T}^{-1}$.)
"""),
    code(r"""
DIM = {"m1": (1, 0, 0), "m2": (1, 0, 0), "k": (1, 0, -2), "b": (1, 0, -1), "l": (0, 1, 0), "g": (0, 1, -2)}
DIM_Q, DIM_QD, DIM_U = [(0, 1, 0), (0, 0, 0)], [(0, 1, -1), (0, 0, -1)], [(1, 1, -2), (1, 1, -2)]


def scale(dims, factors):
    return np.prod(np.asarray(factors) ** np.asarray(dims), axis=-1)


def evaluate(factors):
    p = {name: value * scale(DIM[name], factors) for name, value in params.items()}
    qs, qds, us = q * scale(DIM_Q, factors), qd * scale(DIM_QD, factors), u * scale(DIM_U, factors)
    Q, J, M = gen_forces(0.0, qs, qds, p, us), tip_jacobian(qs, p), mass_matrix(qs, qds, p)
    return {"Q_x": Q[0], "Q_theta": Q[1], "∂r_tip/∂x (horizontal)": J[0, 0], "∂r_tip/∂theta (horizontal)": J[0, 1],
            "M_xx": M[0, 0], "M_x,theta": M[0, 1], "M_theta,theta": M[1, 1]}


base = evaluate((1.0, 1.0, 1.0))
scaled = [evaluate(f) for f in ((2.0, 1.0, 1.0), (1.0, 2.0, 1.0), (1.0, 1.0, 2.0))]
print(f"{'quantity':28s} {'kg':>4s} {'m':>4s} {'s':>4s}   units")
for name in base:
    e = [round(float(np.log2(s[name] / base[name])), 6) for s in scaled]
    unit = " ".join(f"{b}^{int(x)}" if x != 1 else b for b, x in zip(("kg", "m", "s"), e, strict=True) if x != 0)
    named = {"kg m s^-2": " = N", "kg m^2 s^-2": " = N m"}.get(unit, "")
    print(f"{name:28s} {e[0]:4.0f} {e[1]:4.0f} {e[2]:4.0f}   {unit or '1 (dimensionless)'}{named}")
"""),
    md(r"""
$Q_x$ comes out in kg m s⁻² = N and $Q_\theta$ in kg m² s⁻² = N·m; the tip Jacobian's $\theta$ column
carries the metre that turns a force into a torque. The mass matrix has kg, kg·m and kg·m² entries, as
it must for $M\ddot q$ to match $f$ row by row.

## 4. Simulation

`jaxlag.simulate` integrates $M(q)\ddot q = f$ (RK4 by default, jit-compiled). A multisine push on the
cart ($F_1$, known input samples) with the rod released at $\theta_0 = 0.5$ rad:
"""),
    code(r"""
ts = np.linspace(0.0, 10.0, 1001)
F1 = np.asarray(jaxlag.multisine(ts, amplitude=2.0))
inputs = np.stack([F1, np.zeros_like(F1)], axis=1)
traj = jaxlag.simulate(system=system, params=params, q0=np.array([0.0, 0.5]), qd0=np.zeros(2), ts=ts,
                       inputs=inputs)
print(traj.message)

fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
axes[0].plot(ts, F1, "C2", label="$F_1(t)$ on the cart")
axes[0].set_ylabel("force [N]")
axes[1].plot(ts, traj.q[:, 0], "C0", label="cart position $x(t)$")
axes[1].set_ylabel("$x$ [m]")
axes[2].plot(ts, traj.q[:, 1], "C3", label=r"rod angle $\theta(t)$")
axes[2].set_ylabel(r"$\theta$ [rad]")
axes[2].set_xlabel("time $t$ [s]")
for a in axes:
    a.legend(loc="upper right")
axes[0].set_title("forced response of the cart and pendulum")
plt.tight_layout()
plt.show()
"""),
    md(r"""
## 5. Energy balance

The mechanical energy is $E = \dot q\cdot\partial L/\partial\dot q - L = T + V$. From Lagrange's equations
its rate of change is the power of the non-conservative generalized forces,

$$ \frac{dE}{dt} = Q\cdot\dot q = \underbrace{F_1\dot x + F_2\,\dot x_{tip}}_{P_{in}\ \text{(input power)}}
   - \underbrace{b\,\dot x^2}_{P_{diss}\ \text{(dissipated power)}}, \qquad
   E(t) - E(0) = W_{in}(t) - W_{diss}(t), \quad W = \int_0^t P\,dt' , $$

where $\dot x_{tip} = \dot x + l\cos\theta\,\dot\theta$ is the horizontal velocity of the rod's tip.

`jaxlag.energy_balance(system, params, traj, inputs)` evaluates all of it at the samples of a trajectory:
$E$ (`system.energy`), the powers ($P_{diss} = \dot q\cdot\partial D/\partial\dot q$ from
`system.dissipated_power`; $P_{in}$ from the generalized forces of the point forces), the two works
accumulated from the samples, and the **balance residual** $E(t) - E(0) + W_{diss}(t) - W_{in}(t)$, which is
zero for the exact motion. The works use the corrected trapezoid rule
$\Delta W = \tfrac h2 (P_i + P_{i+1}) + \tfrac{h^2}{12}(\dot P_i - \dot P_{i+1})$, with $\dot P$ by autodiff
along the motion: fourth order, like RK4, so what the residual shows is the simulation's own error.

Three motions, each 10 s with 10 ms RK4 steps: (1) $b = 0$ and no force, where $E$ must be constant;
(2) $b = 1$ N s/m and no force, where the energy lost must equal the dissipated work; (3) the forced motion
of section 4 ($b = 0.3$ N s/m, multisine $F_1$), where the change of $E$ must equal input minus dissipated work.
"""),
    code(r"""
q0_e, qd0_e = np.array([0.1, 1.0]), np.zeros(2)
p_cons, p_damp = dict(params, b=0.0), dict(params, b=1.0)
tr_cons = jaxlag.simulate(system=system, params=p_cons, q0=q0_e, qd0=qd0_e, ts=ts)
tr_damp = jaxlag.simulate(system=system, params=p_damp, q0=q0_e, qd0=qd0_e, ts=ts)
balances = {"b = 0, no force": jaxlag.energy_balance(system, p_cons, tr_cons),
            "b = 1 N s/m, no force": jaxlag.energy_balance(system, p_damp, tr_damp)}
balances["b = 0.3 N s/m, forced by F1"] = jaxlag.energy_balance(system, params, traj, inputs=inputs)  # section 4

print(f"{'motion':30s} {'E(0) [J]':>9s} {'E(T)-E(0) [J]':>14s} {'W_in(T) [J]':>12s} {'W_diss(T) [J]':>14s} "
      f"{'max |residual| [J]':>19s}")
for label, bal in balances.items():
    print(f"{label:30s} {bal.energy[0]:9.6f} {bal.energy[-1] - bal.energy[0]:14.6g} {bal.input_work[-1]:12.6g} "
          f"{bal.dissipated_work[-1]:14.6g} {np.max(np.abs(bal.residual)):19.2e}")

damped = balances["b = 1 N s/m, no force"]
trapezoid = jaxlag.energy_balance(system, p_damp, tr_damp, quadrature="trapezoid")
print(f"\nb = 1, the same samples with the plain trapezoid rule (second order): max |residual| = "
      f"{np.max(np.abs(trapezoid.residual)):.2e} J")
"""),
    code(r"""
fig, axes = plt.subplots(2, 2, figsize=(13, 7.5))
cons, forced = balances["b = 0, no force"], balances["b = 0.3 N s/m, forced by F1"]
ax = axes[0, 0]
ax.plot(ts, cons.energy - cons.energy[0], label="$E(t) - E(0)$, RK4, 10 ms steps")
ax.set(xlabel="time $t$ [s]", ylabel="$E(t) - E(0)$ [J]", title=f"$b = 0$, no force: $E(0)$ = {cons.energy[0]:.4f} J conserved")
ax.ticklabel_format(axis="y", style="sci", scilimits=(0, 0))
ax = axes[0, 1]
ax.plot(ts, damped.energy[0] - damped.energy, lw=4, alpha=0.45, label="energy lost $E(0) - E(t)$")
ax.plot(ts, damped.dissipated_work, "k--", label=r"dissipated work $W_{diss} = \int_0^t b\,\dot x^2\,dt'$")
ax.set(xlabel="time $t$ [s]", ylabel="energy [J]", title="$b = 1$ N s/m, no force: decay = dissipated work")
ax = axes[1, 0]
ax.plot(ts, forced.input_work, "C2", label="input work $W_{in}$ (F1 on the cart)")
ax.plot(ts, forced.dissipated_work, "C3", label="dissipated work $W_{diss}$")
ax.plot(ts, forced.energy - forced.energy[0], lw=4, alpha=0.45, color="C0", label="$E(t) - E(0)$")
ax.plot(ts, forced.input_work - forced.dissipated_work, "k--", label="$W_{in} - W_{diss}$")
ax.set(xlabel="time $t$ [s]", ylabel="energy [J]", title="$b = 0.3$ N s/m, forced by $F_1$ (section 4)")
ax = axes[1, 1]
for (label, bal), color in zip(balances.items(), ("C0", "C1", "C2"), strict=True):
    ax.semilogy(ts[1:], np.abs(bal.residual[1:]) + 1e-300, color=color, lw=1, label=label)
ax.semilogy(ts[1:], np.abs(trapezoid.residual[1:]), "C1:", lw=1, label="b = 1 N s/m, trapezoid rule")
ax.set(xlabel="time $t$ [s]", ylabel=r"$|E(t) - E(0) + W_{diss} - W_{in}|$ [J]", title="balance residual",
       ylim=(1e-13, None))
for a in axes.flat:
    a.legend(loc="best", fontsize=8)
plt.tight_layout()
plt.show()
"""),
    md(r"""
Without damping or force the energy is constant to about $10^{-7}$ of its value (RK4's error, which
falls as $h^4$ with the step $h$; `tests/test_energy.py` measures the order). With damping the energy lost
lies on the dissipated work, and under the push the energy follows input minus dissipated work, to
$\sim 10^{-7}$ J out of 1 J in every case. The plain trapezoid rule on the same samples leaves a residual
a few hundred times larger: its own quadrature error, not the simulation's.

**What to take away.** Three short energy functions and two point forces are the entire model. Automatic
differentiation gives the mass matrix, the Coriolis-like and coupling terms and the generalized forces that
the hand derivation gives — at every state, in the right units — and the simulated motion respects the
energy balance the physics demands. Notebook 02 turns the question around: given measured motion, what are
$m_1$, $m_2$, $k$ and $b$?
"""),
]


# =====================================================================================================
# 02 — identifying m1, m2, k, b
# =====================================================================================================
NB02 = [
    md(r"""
# Identifying $m_1$, $m_2$, $k$ and $b$ from measured motion

The cart-and-pendulum of notebook 01 has parameters $p = (m_1, m_2, k, b)$ that we do not know; the rod
length $l = 0.8$ m and $g = 9.81$ m/s² are known. We push the cart with a known force $F_1(t)$ and measure
the cart position $x$ and the rod angle $\theta$ at 50 Hz with noise $\sigma = 10^{-3}$ (m, rad).

**Output-error identification.** For a candidate $p$ (and an initial state $x_0 = (q_0, \dot q_0)$, which
we do not know either and estimate alongside) simulate, and compare with the data:

$$ r(p, x_0) = \big(y_i - h(x(t_i;\,p, x_0))\big)_{i=1..N}, \qquad
   \min_{p,\,x_0}\ \tfrac12\,\lVert r\rVert^2 . $$

Positive parameters are estimated as $z = \ln p$. Three optimizers are available in `identification.fit`,
all running inside one compiled loop, with the Jacobian $J = \partial r/\partial z$ by forward-mode
autodiff through the integrator:

* `"gd"` — preconditioned gradient descent, $\delta = -\alpha\,D^{-1} J^{\mathsf T} r$ with a line search;
* `"adam"` — Adam, a gradient method with per-coordinate step sizes from running moments;
* `"lm"` — Levenberg–Marquardt, $(J^{\mathsf T}J + \lambda\,\mathrm{diag}\,J^{\mathsf T}J)\,\delta = -J^{\mathsf T} r$,
  which uses the least-squares structure (Gauss–Newton near the optimum).

At the optimum the Gauss–Newton covariance $\hat\sigma^2 (J^{\mathsf T}J)^{-1}$ gives standard errors and
95 % confidence intervals, and the singular values of the (scaled) sensitivity tell whether the data
determine the parameters at all.
"""),
    code(r"""
import time

import matplotlib.pyplot as plt
import numpy as np

import identification as idf
import jaxlag

plt.rcParams.update({"figure.dpi": 100, "axes.grid": True, "grid.alpha": 0.3})
cart = jaxlag.models.cart_pendulum()
truth = cart.defaults                              # m1 = 1 kg, m2 = 0.5 kg, k = 20 N/m, b = 0.3 N s/m
FIXED = {"l": truth["l"], "g": truth["g"]}
FREE = ("m1", "m2", "k", "b")
UNIT = {"m1": "kg", "m2": "kg", "k": "N/m", "b": "N s/m"}
guess = {"m1": 1.4, "m2": 0.35, "k": 28.0, "b": 0.21}   # 30-40 % off
data = idf.synthetic_experiment(cart, truth, duration=10.0, rate=50.0, noise=1e-3, seed=0)
print(f"{data.n_samples} samples of {data.observed}; inputs {tuple(data.inputs)}")
"""),
    code(r"""
fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
axes[0].plot(data.t, data.inputs["F1"], "C2", label="known input $F_1$")
axes[0].set_ylabel("force [N]")
axes[1].plot(data.t, data.observations["x"], ".", ms=3, label="measured $x$")
axes[1].set_ylabel("$x$ [m]")
axes[2].plot(data.t, data.observations["theta"], ".", ms=3, color="C3", label=r"measured $\theta$")
axes[2].set(xlabel="time $t$ [s]", ylabel=r"$\theta$ [rad]")
for a in axes:
    a.legend(loc="upper right")
axes[0].set_title("the experiment: 10 s at 50 Hz, noise σ = 1e-3")
plt.tight_layout()
plt.show()
"""),
    md(r"""
## 1. Three optimizers on the same data

Each call compiles one program for the problem's structure and the data shapes (the compile time is
reported separately), then runs it.
"""),
    code(r"""
fits = {}
for method in ("gd", "adam", "lm"):
    fits[method] = res = idf.fit(cart, data, guess=guess, fixed=FIXED, method=method)
    print(f"--- {method}: compile {res.timings['compile_s']:.1f} s, run {res.timings['run_s']:.2f} s")
    print(res.summary(truth))
"""),
    code(r"""
m_data = fits["lm"].n_data
floor = 0.5 * (m_data - 4 - 4) * 1e-3**2          # expected ½‖r‖² at the optimum: ½ (N - n_z) σ²
fig, ax = plt.subplots(figsize=(8, 4.5))
for method, res in fits.items():
    c = res.history["cost"]
    ax.plot(np.arange(1, c.size + 1), c, label=f"{method}: {res.iterations} iterations, {res.timings['run_s']:.2f} s")
ax.axhline(floor, color="k", ls=":", label=r"noise floor $\frac{1}{2}(N - n_z)\,\sigma^2$")
ax.set(xscale="log", yscale="log", xlabel="iteration + 1", ylabel="cost ½‖r‖² [m², rad²]",
       title="convergence from a guess 30–40 % off")
ax.legend()
plt.show()
for method, res in fits.items():
    dev = max(abs(res.params[k] / fits["lm"].params[k] - 1) for k in FREE)
    print(f"{method:>4}: converged = {res.converged!s:5} ({res.reason}); largest relative difference from lm {dev:.1e}")
"""),
    md(r"""
All three reach the same minimum, at the noise floor. Levenberg–Marquardt needs about ten iterations —
each is a Gauss–Newton step on a problem whose residual is small at the optimum — while the gradient
methods need hundreds to thousands. That is why `"lm"` is the default. Read the status lines with the
numbers: a gradient method may stop with "no step reduces the cost" although its estimate agrees with
Levenberg–Marquardt's to many digits — its line search has run out of representable decrease *at* the
minimum, so the estimate is fine and the verdict merely pessimistic.

## 2. Fitted versus measured

The fit returns the model simulated at the estimates (parameters and estimated initial state) for every
observed channel, `FitResult.predicted` (one dict per experiment). Lay it over the data: the residuals
should be white noise of standard deviation $\sigma = 10^{-3}$.
"""),
    code(r"""
best = fits["lm"]
fig, axes = plt.subplots(2, 2, figsize=(12, 5.5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
for j, (name, unit, small) in enumerate((("x", "m", "mm"), ("theta", "rad", "mrad"))):
    y, yhat = data.observations[name], best.predicted[0][name]
    label = "$x$" if name == "x" else r"$\theta$"
    axes[0, j].plot(data.t, y, ".", ms=3, color="0.5", label=f"measured {label}")
    axes[0, j].plot(data.t, yhat, f"C{3 * j}", label=f"fitted model {label}")
    axes[0, j].set(ylabel=f"{label} [{unit}]")
    axes[0, j].legend(loc="upper right")
    axes[1, j].plot(data.t, 1e3 * (y - yhat), ".", ms=2, color=f"C{3 * j}",
                    label=f"residual, RMS {1e3 * np.std(y - yhat):.3f} {small}")
    axes[1, j].axhspan(-1, 1, color="0.85", label="± σ")
    axes[1, j].set(xlabel="time $t$ [s]", ylabel=f"residual [{small}]")
    axes[1, j].legend(loc="upper right", fontsize=9)
axes[0, 0].set_title("cart position")
axes[0, 1].set_title("rod angle")
plt.tight_layout()
plt.show()
"""),
    md(r"""
## 3. Confidence intervals

The 95 % intervals from the Gauss–Newton covariance (formed on $\ln p$ and mapped back), shown as the
relative error $\hat p/p_{\rm true} - 1$. The truth should lie inside about 95 % of the time — notebook 03
checks that claim over a thousand experiments.
"""),
    code(r"""
fig, ax = plt.subplots(figsize=(7, 4))
for i, name in enumerate(FREE):
    est, (lo, hi) = best.params[name], best.ci95[name]
    rel = 100 * (est / truth[name] - 1)
    err = [[100 * (est - lo) / truth[name]], [100 * (hi - est) / truth[name]]]
    ax.errorbar(i, rel, yerr=err, fmt="o", capsize=6, color=f"C{i}",
                label=f"{name} = {est:.5g} {UNIT[name]}, 95 % CI [{lo:.5g}, {hi:.5g}]")
ax.axhline(0.0, color="k", lw=1, label="truth")
ax.set(xticks=range(4), xticklabels=[f"${n[0]}_{n[1]}$" if len(n) == 2 else f"${n}$" for n in FREE],
       xlabel="parameter", ylabel="estimate / truth − 1 [%]", title="estimates with 95 % confidence intervals")
ax.legend(fontsize=8, loc="best")
plt.show()
"""),
    md(r"""
## 4. Identifiability: what a free response cannot tell

Without an input, the equations of motion are

$$ \big(m_1 A + m_2 B(q)\big)\,\ddot q = -k\,x\,e_1 - b\,\dot x\,e_1 + m_2\, C(q,\dot q), $$

linear in $(m_1, m_2, k, b)$ (with $l$, $g$ known). Multiply all four by the same $c > 0$: both sides
scale by $c$ and the motion is unchanged. A free response can therefore determine only the **ratios**
$m_2/m_1$, $k/m_1$, $b/m_1$ — the direction $\ln m_1 + \ln m_2 + \ln k + \ln b$ is invisible. A known
force in newtons fixes the scale: $F_1$ enters unscaled, so the forced response determines all four.

The fit detects this from the singular values of the scaled sensitivity $\partial r/\partial\ln p$:
"""),
    code(r"""
free = idf.synthetic_experiment(cart, truth, duration=10.0, rate=50.0, noise=1e-3, seed=1,
                                free_response=True, q0=(0.1, 0.5), qd0=(0.0, 0.0))
res_free = idf.fit(cart, free, guess=guess, fixed=FIXED, method="lm")   # same shapes: no recompilation
res_forced = fits["lm"]
print("free response:   identifiable =", res_free.identifiable)
print("  message:", res_free.message)
print("  undetermined direction (in ln p):", {k: round(v, 3) for k, v in res_free.undetermined[0].items()})
print("  standard errors:", res_free.stderr)
print("  the ratios are determined:")
for name in ("m2", "k", "b"):
    r_est, r_true = res_free.params[name] / res_free.params["m1"], truth[name] / truth["m1"]
    print(f"    {name}/m1 = {r_est:.5f}  (truth {r_true:.5f}, error {100 * (r_est / r_true - 1):+.3f} %)")
print("forced response: identifiable =", res_forced.identifiable, "|", res_forced.message)
"""),
    code(r"""
# the cost along the invisible direction: scale (m1, m2, k, b) by c at each fit's optimum
def cost_along_scale(res, exp, c):
    p = {**res.params, **res.fixed}
    p.update({name: c * res.params[name] for name in FREE})
    x0 = res.initial_states[0]
    tr = jaxlag.simulate(system=cart, params=p, q0=x0["q0"], qd0=x0["qd0"], ts=exp.t, inputs=exp.arrays(cart)["u"])
    y = np.stack([exp.observations[k] for k in ("x", "theta")], axis=1)
    return 0.5 * np.sum((y - np.asarray(tr.q)) ** 2)


cs = np.geomspace(0.7, 1 / 0.7, 31)                  # symmetric in ln c, includes c = 1
fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
for res, label, color in ((res_forced, "forced response", "C0"), (res_free, "free response", "C3")):
    s = res.singular_values / res.singular_values[0]
    axes[0].semilogy(np.arange(1, 5), s, "o-", color=color, label=label)
    axes[1].semilogy(cs, [cost_along_scale(res, data if res is res_forced else free, c) for c in cs],
                     "o-", ms=3, color=color, label=label)
axes[0].axhline(res_free.settings["identifiability_rtol"], color="k", ls=":", label="identifiability threshold")
axes[0].set(xticks=range(1, 5), xlabel="singular value index", ylabel=r"$\sigma_i / \sigma_1$ (scaled sensitivity) [–]",
            title="singular values of ∂r/∂ln p")
axes[1].set(xlabel=r"common scale factor $c$ on $(m_1, m_2, k, b)$ [–]",
            ylabel="cost ½‖r‖² [m², rad²]", title="cost along $p \\to c\\,p$")
for a in axes:
    a.legend()
plt.tight_layout()
plt.show()
"""),
    md(r"""
In free response the smallest singular value collapses to rounding level and the cost is flat along
$p \to c\,p$: the software reports the parameters as not identifiable, names the undetermined direction
(all four with equal weight, i.e. $\ln(m_1 m_2 k b)$), gives them infinite standard errors rather than
misleadingly tight ones — yet the ratios it returns are accurate. With the known force the same
direction costs a lot, and all four parameters are determined.

## 5. Long records: single versus multiple shooting

On a long record of a large swing the single-shooting cost is treacherous. Release the rod at
$\theta_0 = 2.5$ rad, near the top, and excite the cart for 20 s: the simulated trajectory depends so
sensitively on the parameters that, after a few seconds, a wrong guess predicts a motion unrelated to the
data and the cost surface is full of local minima.

**Multiple shooting** cuts the record into $S$ segments of length $T/S$, gives each segment its own
initial state $s_j$ (initialised from the data) and simulates them independently:

$$ \min_{p,\,s_1..s_S}\ \tfrac12 \sum_j \sum_{t_i\in\text{seg } j} \lVert y_i - h(x(t_i;\,p, s_j))\rVert^2
   + \tfrac12 \sum_j \lVert c \odot (x(t_{j+1};\,p, s_j) - s_{j+1})\rVert^2 . $$

Each segment is short, so it stays close to the data even for a poor $p$, and the continuity residuals
(second sum) pull the segments into one trajectory as the fit converges. `identification.fit` then
polishes the result with single shooting, so the final estimate and its uncertainty are those of one
continuous trajectory.
"""),
    code(r"""
# 20 s at 25 Hz: 501 samples like the first experiment, so single shooting reuses its compiled program
long = idf.synthetic_experiment(cart, truth, duration=20.0, rate=25.0, noise=1e-3, seed=3,
                                q0=(0.05, 2.5), qd0=(0.0, 0.0))
SEGMENTS = 20                                           # of 1 s each
far = {"m1": 0.7, "m2": 0.6, "k": 14.0, "b": 0.6}       # factors 0.7, 1.2, 0.7, 2.0


def rel_err(res):
    return max(abs(res.params[k] / truth[k] - 1) for k in FREE)


single = idf.fit(cart, long, guess=far, fixed=FIXED, shooting="single")
multi = idf.fit(cart, long, guess=far, fixed=FIXED, shooting="multiple", segments=SEGMENTS)
for label, res in (("single shooting", single), (f"multiple shooting, {SEGMENTS} segments", multi)):
    print(f"--- {label}: compile {res.timings['compile_s']:.1f} s, run {res.timings['run_s']:.2f} s, "
          f"largest relative error {rel_err(res):.1e}")
    print(res.summary(truth))
"""),
    code(r"""
fig, axes = plt.subplots(1, 2, figsize=(13, 4.3), gridspec_kw={"width_ratios": [2, 1]})
axes[0].plot(long.t, long.observations["theta"], ".", ms=2, color="0.5", label=r"measured $\theta$")
axes[0].plot(long.t, single.predicted[0]["theta"], "C1", lw=1.2,
             label=f"single shooting (error {rel_err(single):.0%})")
axes[0].plot(long.t, multi.predicted[0]["theta"], "C0--", lw=1.2,
             label=f"multiple shooting (error {rel_err(multi):.0e})")
axes[0].set(xlabel="time $t$ [s]", ylabel=r"$\theta$ [rad] (the rod goes over the top)",
            title="20 s record at 25 Hz, rod released at 2.5 rad")
axes[0].legend(loc="lower left", fontsize=9)
c = single.history["cost"]
axes[1].plot(np.arange(c.size), c, "C1", label="single shooting")
cm = multi.history["multiple_shooting_cost"]
axes[1].plot(np.arange(cm.size), cm, "C0", label=f"multiple shooting ({SEGMENTS} segments)")
cp = multi.history["cost"]
axes[1].plot(cm.size - 1 + np.arange(cp.size), cp, "C0:", lw=2, label="… then single-shooting polish")
axes[1].axhline(0.5 * long.n_samples * 2 * 1e-6, color="k", ls=":", lw=1,
                label=r"noise floor $\approx\frac{1}{2}N\sigma^2$")
axes[1].set(yscale="log", xlabel="iteration", ylabel="cost ½‖r‖² [m², rad²]", title="convergence")
axes[1].legend(fontsize=8)
plt.tight_layout()
plt.show()
"""),
    md(r"""
**How wide is each basin?** One guess is an anecdote. Try several more, drawn log-uniformly between 0.5
and 1.6 times the truth for each parameter (same shapes, so no recompilation):
"""),
    code(r"""
rng = np.random.default_rng(0)
guesses = [far] + [{k: truth[k] * f for k, f in zip(FREE, np.exp(rng.uniform(np.log(0.5), np.log(1.6), 4)),
                                                      strict=True)} for _ in range(6)]
runs = {"single": [single], "multiple": [multi]}          # guess 0 is `far`, fitted above
t0 = time.perf_counter()
for g in guesses[1:]:
    runs["single"].append(idf.fit(cart, long, guess=g, fixed=FIXED, shooting="single"))
    runs["multiple"].append(idf.fit(cart, long, guess=g, fixed=FIXED, shooting="multiple", segments=SEGMENTS))
errors = {k: [rel_err(r) for r in v] for k, v in runs.items()}
print(f"{len(guesses) - 1} more guesses x 2 fits in {time.perf_counter() - t0:.1f} s")
tol = 1e-2
for k, v in errors.items():
    print(f"{k:9s} shooting reached the truth (error < {tol:.0%}) from {sum(e < tol for e in v)} of {len(v)} guesses")

fig, ax = plt.subplots(figsize=(8, 4))
idx = np.arange(len(guesses))
bars = ax.bar(idx - 0.2, errors["single"], 0.4, color="C1", label="single shooting")
ax.bar_label(bars, labels=["conv.*" if r.converged else "max_iter" if r.status == 5 else "stuck"
                           for r in runs["single"]], fontsize=7)
ax.bar(idx + 0.2, errors["multiple"], 0.4, color="C0", label=f"multiple shooting ({SEGMENTS} segments)")
ax.axhline(tol, color="k", ls=":", label="1 % (success threshold)")
ax.set(yscale="log", ylim=(1e-5, 1e2), xticks=idx, xticklabels=[f"guess {i}" for i in idx], xlabel="starting guess",
       ylabel="largest relative parameter error [–]", title="basin of attraction on the 20 s record")
ax.legend(loc="upper center", ncol=3, fontsize=8)
plt.show()
"""),
    md(r"""
Single shooting stops far from the truth from every one of these starts — either at `max_iter` wandering
through the rugged cost, or "converged" (marked *) at a wrong local minimum whose cost is orders of magnitude
above the noise floor: a local optimizer's "converged" means only that it cannot improve, so always compare
the final cost, or the fit quality, with the noise level. Multiple shooting
reaches the truth from all of them: short segments keep the residual nearly quadratic in $p$, widening the
basin of attraction far beyond that of single shooting. It costs more per iteration (20 segments with 4
initial-state components each: 80 more unknowns), which is why single shooting remains the default for
short, well-behaved records.
"""),
]


# =====================================================================================================
# 03 — batch identification and speed
# =====================================================================================================
NB03 = [
    md(r"""
# A thousand fits at once: batch identification, coverage and speed

A 95 % confidence interval makes a frequentist promise: **if the experiment were repeated many times,
the interval would contain the true value in 95 % of the repetitions.** One fit (notebook 02) cannot test
that; a thousand can. `identification.fit_batch` runs independent fits of many equal-shape experiments
as *one* program — the single-experiment fit under `jax.vmap` — so the thousand fits cost one compilation
and run together. It uses every core by itself: the batch is cut into one part per core, each fitted
by the same compiled program from its own thread (one XLA:CPU program runs on one core).

The Monte-Carlo study: the same cart-and-pendulum ($m_1 = 1$ kg, $m_2 = 0.5$ kg, $k = 20$ N/m,
$b = 0.3$ N s/m), 1000 short experiments (4 s at 50 Hz, the model's multisine push on the cart) that
differ only in their measurement noise ($\sigma = 10^{-3}$, a different seed each), each fitted from its
own random guess 30–50 % off. We look at

1. the distribution of the estimates against the truth and against the predicted standard errors,
2. the coverage of the 95 % intervals: the fraction $\hat c$ that contain the truth. If the intervals
   are right, $1000\,\hat c \sim \mathrm{Binomial}(1000, 0.95)$, so $\hat c$ should fall in the band
   $0.95 \pm 1.96\sqrt{0.95\cdot 0.05/1000} \approx [0.936, 0.964]$ 95 % of the time,
3. where the time goes: compilation versus running, and how the speed compares with other tools.
"""),
    code(r"""
import json
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Patch
from scipy import stats

import identification as idf
import jaxlag

plt.rcParams.update({"figure.dpi": 100, "axes.grid": True, "grid.alpha": 0.3})
cart = jaxlag.models.cart_pendulum()
truth = cart.defaults
FIXED = {"l": truth["l"], "g": truth["g"]}
FREE = ("m1", "m2", "k", "b")
UNIT = {"m1": "kg", "m2": "kg", "k": "N/m", "b": "N s/m"}
B = 1000

t0 = time.perf_counter()
batch = [idf.synthetic_experiment(cart, truth, duration=4.0, rate=50.0, noise=1e-3, seed=s) for s in range(B)]
rng = np.random.default_rng(2024)
factor = 1 + rng.choice([-1.0, 1.0], (B, 4)) * rng.uniform(0.3, 0.5, (B, 4))     # 30-50 % off, either side
guesses = {name: truth[name] * factor[:, i] for i, name in enumerate(FREE)}
print(f"{B} experiments of {batch[0].n_samples} samples made in {time.perf_counter() - t0:.1f} s")
"""),
    code(r"""
t0 = time.perf_counter()
res = idf.fit_batch(cart, batch, guess=guesses, fixed=FIXED, method="lm")
wall = time.perf_counter() - t0
print(res.summary())
print(f"wall time of the fit_batch call: {wall:.1f} s "
      f"(compile {res.timings['compile_s']:.1f} s + run {res.timings['run_s']:.1f} s + host-side preparation)")
reasons, counts = np.unique(res.reasons, return_counts=True)
print("status counts:", {str(r): int(n) for r, n in zip(reasons, counts, strict=True)})
"""),
    md(r"""
## 1. The estimates

Histograms of the 1000 estimates, with the truth, and the normal density that the fits themselves predict
(centred on the truth, width = the median reported standard error). If the uncertainty analysis is right,
the histogram and the curve agree.
"""),
    code(r"""
fig, axes = plt.subplots(1, 4, figsize=(15, 3.8))
for ax, name in zip(axes, FREE, strict=True):
    v, se = res.params[name], np.median(res.stderr[name])
    ax.hist(v, bins=40, density=True, color="C0", alpha=0.6, label=f"{B} estimates")
    grid = np.linspace(v.min(), v.max(), 200)
    ax.plot(grid, stats.norm.pdf(grid, truth[name], se), "k-", label=f"N(truth, median s.e. {se:.2g})")
    ax.axvline(truth[name], color="C3", lw=2, label=f"truth {truth[name]:g}")
    ax.set(xlabel=f"{name} [{UNIT[name]}]", ylabel=f"probability density [1/({UNIT[name]})]")
    ax.set_ylim(top=1.5 * ax.get_ylim()[1])
    ax.xaxis.set_major_locator(plt.MaxNLocator(4))
    ax.legend(fontsize=7, loc="upper left")
    ax.ticklabel_format(axis="x", useOffset=False)
fig.suptitle("1000 independent fits, each from its own guess 30–50 % off")
plt.tight_layout()
plt.show()
for name in FREE:
    v = res.params[name]
    print(f"{name:>3}: mean {v.mean():.6g} (truth {truth[name]:g}), sample std {v.std(ddof=1):.3g}, "
          f"median reported s.e. {np.median(res.stderr[name]):.3g}")
"""),
    md(r"""
## 2. Coverage of the 95 % confidence intervals
"""),
    code(r"""
inside = {name: (res.ci95[name][:, 0] <= truth[name]) & (truth[name] <= res.ci95[name][:, 1]) for name in FREE}
coverage = {name: float(v.mean()) for name, v in inside.items()}
lo, hi = stats.binom.interval(0.95, B, 0.95)
print("coverage:", {k: f"{v:.3f}" for k, v in coverage.items()}, f"| binomial 95 % band [{lo / B:.3f}, {hi / B:.3f}]")

fig, ax = plt.subplots(figsize=(7, 4))
ax.axhspan(lo / B, hi / B, color="0.85", label=f"binomial 95 % band for n = {B}")
ax.axhline(0.95, color="k", ls="--", label="nominal 0.95")
ax.plot(range(4), [coverage[n] for n in FREE], "o", ms=10, color="C0", label="observed coverage")
ax.set(xticks=range(4), xticklabels=list(FREE), xlabel="parameter", ylim=(0.90, 1.0),
       ylabel="fraction of 95 % CIs containing the truth [–]", title="Monte-Carlo coverage of the 95 % intervals")
ax.legend(loc="lower right")
plt.show()
"""),
    md(r"""
The observed coverages sit inside the band that sampling alone explains: the reported intervals mean what
they say (for this well-excited experiment at this noise level, where the linearisation behind the
Gauss–Newton covariance is accurate).

## 3. Where the time goes

`res.timings` separates the one-off compilation of the vmapped program from running it. The compile
time hardly depends on the batch size (though a new batch size is a new shape, and compiles again); the
run time grows with it. A second batch of the same shapes reuses the compiled program. The rest of the
wall time is spent on the host, preparing the 1000 problems before the compiled program starts.
"""),
    code(r"""
host = wall - res.timings["compile_s"] - res.timings["run_s"]
parts = {"compile (once)": res.timings["compile_s"], f"run ({B} fits)": res.timings["run_s"],
         "host-side preparation": host}
fig, ax = plt.subplots(figsize=(8, 2.4))
left = 0.0
for (label, seconds), color in zip(parts.items(), ("C1", "C0", "C7"), strict=True):
    ax.barh(0, seconds, left=left, color=color, label=f"{label}: {seconds:.1f} s")
    left += seconds
ax.set(yticks=[], xlabel="wall time [s]",
       title=f"fit_batch of {B} experiments: {res.fits_per_second:.0f} fits/s once compiled "
             f"({1e3 / res.fits_per_second:.1f} ms per fit)")
ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.4), ncol=3, fontsize=9)
plt.show()
"""),
    md(r"""
## 4. Against peers

The benchmarks in `benchmarks/` (run `python -m benchmarks.simulate` and `python -m benchmarks.fit`)
time jaxlag against hand-written closed forms, numba and scipy on the same problems and write JSON files to
`benchmarks/results/`. This cell plots whatever results it finds there; it does not run the benchmarks
(they take longer than this notebook should).
"""),
    code(r"""
RESULTS = Path("..") / "benchmarks" / "results"
found = sorted(RESULTS.glob("*.json")) if RESULTS.is_dir() else []
print("benchmark result files:", [p.name for p in found] or "none")


def load(name):
    # results/<name>.json, or the <name> section of results/all.json
    for path, key in ((RESULTS / f"{name}.json", None), (RESULTS / "all.json", name)):
        if path.exists():
            doc = json.loads(path.read_text())
            doc = doc.get(key) if key else doc
            if isinstance(doc, dict):
                return doc
    return None


def simulate_panels(doc):
    # seconds per trajectory: one trajectory (B = 1), and the largest batch size measured
    res = doc["results"]
    sizes = sorted({int(B) for per_B in res.values() for B in per_B})
    panels = []
    for B in dict.fromkeys([1, sizes[-1]]):
        bars = {c: per_B[str(B)]["seconds"] / B for c, per_B in res.items() if per_B.get(str(B), {}).get("seconds")}
        label = "one trajectory" if B == 1 else f"a batch of {B} trajectories"
        steps = doc.get("problem", {}).get("steps")
        panels.append((f"simulation, {label}" + (f" of {steps} RK4 steps" if steps else "")
                       + ": seconds per trajectory", bars))
    return panels


def fit_panels(doc):
    # seconds per fit: single fits (identification.fit per method, peers) and batched fits per element
    bars = {f"identification.fit ({m})": s["run_s"] for m, s in doc.get("single", {}).items() if s.get("run_s")}
    bars.update({name: p["seconds"] for name, p in doc.get("peers", {}).items() if p.get("seconds")})
    for B_, e in doc.get("batch", {}).items():
        for cand, v in e.items():
            if isinstance(v, dict) and v.get("fits_per_s"):
                bars[f"{cand}, B = {B_}, per fit"] = 1.0 / v["fits_per_s"]
    if doc.get("scipy_numba_loop", {}).get("fits_per_s"):
        bars["scipy + numba, Python loop, per fit"] = 1.0 / doc["scipy_numba_loop"]["fits_per_s"]
    data = doc.get("problem", {}).get("data", "")
    return [("identification: seconds per fit" + (f"\n{data}" if data else ""), bars)]


panels = []
for name, extract in (("simulate", simulate_panels), ("fit", fit_panels)):
    doc = load(name)
    if doc is None:
        continue
    try:
        new = [(t, b) for t, b in extract(doc) if b]
    except (AttributeError, KeyError, TypeError, ValueError, IndexError) as err:
        print(f"{name}: unrecognised result layout ({err!r}); skipped")
        continue
    note = f"{doc.get('machine', {}).get('cpu', 'unknown CPU')}" + (", quick run" if doc.get("quick") else "")
    panels += [(f"{t}\n{note}, load average {doc.get('load_average_start')}", b) for t, b in new]

if not panels:
    print("No benchmark results to plot: benchmarks/results/ has no simulate.json or fit.json yet.\n"
          "Run `python -m benchmarks.simulate` and `python -m benchmarks.fit` from the repository root, then\n"
          "rebuild this notebook (`python notebooks/build.py 03`). The comparison chart is skipped.")
else:
    heights = [1.3 + 0.32 * len(b) for _, b in panels]
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, sum(heights)), squeeze=False,
                             gridspec_kw={"height_ratios": heights})
    for ax, (title, bars) in zip(axes[:, 0], panels, strict=True):
        names = sorted(bars, key=bars.get)
        ours = ["C0" if ("jaxlag" in n or "identification" in n or "fit_batch" in n) else "C7" for n in names]
        ax.barh(names, [bars[n] for n in names], color=ours)
        ax.bar_label(ax.containers[0], labels=[f"{bars[n]:.3g} s" for n in names], fontsize=8, padding=3)
        ax.set(xscale="log", xlabel="time [s] (log scale, lower is better)", title=title)
        ax.set_xlim(right=ax.get_xlim()[1] * 4)
        ax.tick_params(axis="y", labelsize=8)
        ax.legend(handles=[Patch(color="C0", label="jaxlag / identification"), Patch(color="C7", label="peers")],
                  loc="lower right", fontsize=8)
    plt.tight_layout()
    plt.show()
"""),
    md(r"""
Read the chart for what it measures, on the machine it names: hand-written closed forms and numba loops
are the speed of light for one small mechanism, so the generic autodiff path is judged by how close it
comes to them, and by what it offers that they do not — equations derived from three energy functions,
forward- and reverse-mode derivatives through the integrator, and batches under `vmap`. A "quick" run
uses fewer repeats and smaller batches than the full benchmark.
"""),
    md(r"""
**What to take away.** `fit_batch` turns a Monte-Carlo study — a thousand complete nonlinear
identifications with uncertainty analysis — into one call of a few seconds on two cores (measured when
this notebook was built: about 2.6 s of compilation, paid once per experiment shape, and about 0.8 s of
running). The estimates scatter as the reported standard errors predict, and
the 95 % intervals contain the truth about 95 % of the time: the uncertainty that `identification`
reports can be taken at face value for experiments like this one.
"""),
]


NB04 = [
    md('# Identifying real machines\n\nThree public data sets recorded on **real hardware**, each with a different difficulty, fitted with the\nsame library that the other notebooks exercise on synthetic data:\n\n| rig | what is measured | model | figure of merit |\n|---|---|---|---|\n| DFKI double pendulum (acrobot/pendubot, design C.1) | joint angles at ≈ 500 Hz and the **motor torques** | rigid double pendulum + rotor inertia + viscous and smoothed Coulomb friction | measured-torque R² on runs not used for fitting |\n| MultiArm pendulum (single and double arm, cart locked) | encoder angles at 1 kHz, free swings, no input | arm chain in absolute angles, θ = 0 upright | RMS angle error when each segment is simulated from its first sample |\n| Silverbox (electronic Duffing oscillator) | input and output voltage at 610 Hz | ÿ + a ẏ + b y + c y³ = g u + f0 | free-run RMS error on the official test parts |\n\nThe data are the small copies shipped in `data/` (licences and source notes in `data/README.md`). Two\nidentification routes are used:\n\n* **equation error** (`identification.equation_error`): the generalized force that measured\n  $(q, \\dot q, \\ddot q)$ require, $\\tau = \\frac{d}{dt}\\frac{\\partial L}{\\partial \\dot q} - \\frac{\\partial L}{\\partial q} + \\frac{\\partial D}{\\partial \\dot q} - Q_\\text{other}$,\n  comes straight from autodiff of the Lagrangian (`M q̈ − f(u=0)`); derivatives come from a\n  Savitzky–Golay filter that handles non-uniform time stamps (`identification.derivatives`). When the\n  model is linear in the parameters this is one least-squares solve — a fast first estimate;\n* **output error** (`identification.fit`), warm-started from it: simulate, compare, Levenberg–Marquardt;\n  multiple shooting where a long simulation would drift (chaotic double pendulum, controlled rig).\n\nThe full protocols (more runs, sweeps, JSON summaries) are `examples/dfki_double_pendulum.py`,\n`examples/multiarm.py` and `examples/silverbox.py`.'),
    code('import sys, time\nfrom pathlib import Path\n\nROOT = Path.cwd().resolve().parent if Path.cwd().name == "notebooks" else Path.cwd().resolve()\nsys.path.insert(0, str(ROOT))            # this checkout\'s jaxlag / identification\n\nimport numpy as np\nimport matplotlib.pyplot as plt\nimport jax, jax.numpy as jnp\n\nimport jaxlag\nimport identification as idf\nfrom identification.equation_error import equation_error_data, fit_equation_error, predict_inputs, r2_score\nfrom jaxlag.models import dfki_double_pendulum as dfki, multiarm as ma, silverbox as sb\n\nT_START = time.perf_counter()\nplt.rcParams.update({"figure.dpi": 90, "axes.grid": True, "grid.alpha": 0.3})\nprint("jaxlag from", Path(jaxlag.__file__).parent)'),
    md("## 1. DFKI double pendulum: predicting measured motor torques\n\nCoordinates: $q_1$ (shoulder) from the downward vertical, $q_2$ (elbow) **relative** to link 1. The rig's\nmodel $M(q)\\ddot q + C(q,\\dot q)\\dot q - G(q) + F(\\dot q) = \\tau$ is written as a Lagrangian: the motor\nrotors are two kinetic-energy terms, $\\tfrac12 I_r (g_r\\dot q_1)^2 + \\tfrac12 I_r(\\dot q_1 - g_r \\dot q_2)^2$,\nwhich give exactly the rig's $M_{11} \\mathrel{+}= g_r^2 I_r + I_r$, $M_{12} \\mathrel{-}= g_r I_r$,\n$M_{22} \\mathrel{+}= g_r^2 I_r$; friction $b_i\\dot q_i + c_{f,i}\\arctan(100\\,\\dot q_i)$ is a dissipation\nfunction plus a generalized force. Torque data identify only *base parameters*\n($I_1 + m_2 l_1^2$, $I_2$, $m_2 r_2$, $m_1 r_1 + m_2 l_1$, $I_r$, $b_i$, $c_{f,i}$), so $m_2$ and $r_1$ are\nfixed; the torque is then **linear** in $I_1, I_2, m_1, r_2, I_r, b_1, b_2, c_{f1}, c_{f2}$.\n\nWe fit on the five 10 s excitation runs and predict the two swing-up runs (link 1 goes to upright: a\nvery different motion). The Savitzky–Golay window is 121 samples (0.24 s, degree 4): shorter windows\nleave so much noise in $\\ddot q$ that least squares shrinks the inertias (errors in variables) — the\nexample script's `--sweep` shows R² rising from 0.63 (41 samples) to 0.87–0.95 (121)."),
    code('system = dfki.dfki_double_pendulum()\nref = dfki.PUBLISHED["model_2.0"]\nFREE = ("I1", "I2", "m1", "r2", "Ir", "b1", "b2", "cf1", "cf2")\nfixed = {k: v for k, v in ref.items() if k not in FREE}\n\ndef dfki_data(run, window=121):\n    d = dfki.load_run(run)\n    return equation_error_data(system, t=d["time"], q=np.stack([d["pos_meas1"], d["pos_meas2"]], 1),\n                               u=np.stack([d["tau_meas1"], d["tau_meas2"]], 1), window=window, order=4)\n\ndata = {run[-6:]: dfki_data(run) for run in dfki.RUNS}\nexcitation, swing_up = ["143339", "143524", "143601", "143704", "144115"], ["154220", "154548"]\nt0 = time.perf_counter()\nee = fit_equation_error(system, [data[r] for r in excitation], guess={k: ref[k] for k in FREE}, fixed=fixed,\n                        positive=())\nprint(f"{ee.method} least squares on {ee.n_samples} samples in {time.perf_counter() - t0:.1f} s")\nprint(ee.summary(ref, "model_2.0"))'),
    code('sets = {"fitted here": ee.params, "published model_1.0": dfki.PUBLISHED["model_1.0"],\n        "published model_2.0": dfki.PUBLISHED["model_2.0"]}\nprint("R² of the measured torque on the swing-ups (not used for fitting), joint 1 / joint 2")\nfor name, p in sets.items():\n    cells = []\n    for r in swing_up:\n        r2 = r2_score(data[r].info["u_raw"], predict_inputs(system, p, data[r]))\n        cells.append(f"{r}: {r2[0]:.3f} / {r2[1]:.3f}")\n    print(f"  {name:>20}:  " + "    ".join(cells))\nprint("\\nidentifiable base parameters")\nbase = {name: dfki.base_parameters(p) for name, p in sets.items()}\nprint(f"{\'\':>22}" + "".join(f"{k:>13}" for k in base["fitted here"]))\nfor name, b in base.items():\n    print(f"{name:>22}" + "".join(f"{v:13.4g}" for v in b.values()))'),
    code('fig, axes = plt.subplots(2, 2, figsize=(12, 6.5))\nfor i, r in enumerate(["154548", "144115"]):\n    e = data[r]\n    for j in range(2):\n        ax = axes[i, j]\n        ax.plot(e.t, e.info["u_raw"][:, j], color="0.6", lw=0.6, label="measured (motor current)")\n        ax.plot(e.t, predict_inputs(system, ee.params, e)[:, j], "C0", lw=1.0, label="predicted, fitted here")\n        ax.plot(e.t, predict_inputs(system, ref, e)[:, j], "C2:", lw=1.0, label="predicted, model_2.0")\n        ax.set_xlabel("time [s]"); ax.set_ylabel(f"joint {j + 1} torque [N m]")\n        ax.set_title(f"run {r}: {dfki.RUNS[\'20230629-\' + r]}", fontsize=9)\n        ax.legend(fontsize=7)\nfig.suptitle("DFKI double pendulum: measured torque vs the torque the model needs for the measured motion")\nfig.tight_layout()'),
    md("On the swing-ups the fitted set predicts the measured torques at least as well as the authors' sets\n(both joints R² ≈ 0.87–0.95). The bottom row is the run with a *passive* elbow: the measured elbow\ntorque is zero, and the model's predicted elbow torque (spikes at velocity reversals, up to ≈ 0.4 N m)\nshows what the rigid model with smoothed Coulomb friction cannot explain — stiction of the passive\njoint. Leave-one-run-out over all seven runs (in the example script) gives R² ≥ 0.85 on 11 of the 12\ndriven joints; the exception is joint 1 of run 143339 (R² 0.53; published sets 0.29–0.33), where the\nshoulder torque is small and mostly friction."),
    md('## 2. Silverbox: an electronic Duffing oscillator\n\n$\\ddot y + a\\dot y + b y + c y^3 = g\\,u + f_0$ with unit mass (only ratios are identifiable):\n$T = \\tfrac12\\dot y^2$, $V = \\tfrac12 b y^2 + \\tfrac14 c y^4$, $D = \\tfrac12 a \\dot y^2$, $Q = g u + f_0$.\nOfficial split (0-based): train = first 75 % of `[40650:127400]`, test = the last 25 %, arrow =\n`[100:40575]` (growing amplitude: an extrapolation). Equation error gives a first estimate in one\nsolve; output error on the first 5000 training samples (single shooting, RK4 with 2 substeps per\nsample) refines it; the free run over the test parts is a jitted `lax.scan`.'),
    code('sbox = sb.silverbox()\nt, u, y = sb.load()\na0 = sb.SPLIT["train"][0]\ntr = slice(a0, a0 + 5000)\ne_sb = equation_error_data(sbox, t=t[tr], q=y[tr, None], u=u[tr, None], window=11, order=6)\nee_sb = fit_equation_error(sbox, e_sb, guess={"a": 40.0, "b": 1.8e5, "c": 5e5, "gain": 1.5e5, "offset": 1.0},\n                           positive=())\nt0 = time.perf_counter()\noe_sb = idf.fit(sbox, idf.Experiment(t=t[tr], observations={"y": y[tr]}, inputs={"u": u[tr]}),\n                guess=ee_sb.guess(), positive=("a", "b", "c", "gain"), substeps=2)\nprint(f"output error: {oe_sb.reason} after {oe_sb.iterations} iterations ({time.perf_counter() - t0:.1f} s)")\nprint(f"{\'\':>8}{\'equation error\':>16}{\'output error\':>14}")\nfor k in ("a", "b", "c", "gain", "offset"):\n    print(f"{k:>8}{ee_sb.params[k]:16.5g}{oe_sb.params[k]:14.5g}")\n\ndef free_run(p, lo, hi):\n    yd0 = (y[lo + 2] - y[lo]) * sb.FS / 2           # central difference at the second sample\n    tr_ = jaxlag.simulate(system=sbox, params=p, q0=[y[lo + 1]], qd0=[yd0], ts=t[lo + 1:hi],\n                          inputs=u[lo + 1:hi, None], substeps=2)\n    return t[lo + 1:hi], y[lo + 1:hi], np.asarray(tr_.q[:, 0])\n\nruns_sb = {}\nfor name in ("test", "arrow"):\n    tt, ym, ys = free_run(oe_sb.params, *sb.SPLIT[name])\n    runs_sb[name] = (tt, ym, ys)\n    print(f"free run on {name:>5} ({len(tt)} samples): RMS error {1e3 * np.sqrt(np.mean((ys - ym) ** 2)):.3f} mV "\n          f"(signal {1e3 * np.sqrt(np.mean(ym ** 2)):.1f} mV; target ≤ 1.5 mV, README reference fit ≈ 1 mV)")'),
    code('fig, axes = plt.subplots(2, 2, figsize=(12, 6), gridspec_kw={"width_ratios": [1, 2]})\ntt, ym, ys = runs_sb["test"]\nz = slice(2000, 2200)\naxes[0, 0].plot(tt[z], 1e3 * ym[z], color="0.5", lw=2, alpha=0.6, label="measured")\naxes[0, 0].plot(tt[z], 1e3 * ys[z], "C0--", lw=1, label="free-run simulation")\naxes[0, 0].set_ylabel("output y [mV]"); axes[0, 0].set_xlabel("time [s]"); axes[0, 0].legend(fontsize=8)\naxes[0, 0].set_title("test part, zoom", fontsize=9)\naxes[1, 0].plot(tt[z], 1e3 * (ym - ys)[z], "C3", lw=1, label="error, measured − simulated")\naxes[1, 0].set_ylabel("error [mV]"); axes[1, 0].set_xlabel("time [s]"); axes[1, 0].legend(fontsize=8)\nfor i, name in enumerate(("test", "arrow")):\n    tt, ym, ys = runs_sb[name]\n    ax = axes[i, 1]\n    ax.plot(tt, 1e3 * ym, color="0.8", lw=0.4, label="measured output")\n    ax.plot(tt, 1e3 * (ym - ys), "C3", lw=0.4, label=f"error (RMS {1e3 * np.sqrt(np.mean((ym - ys) ** 2)):.2f} mV)")\n    ax.set_ylabel("output, error [mV]"); ax.set_xlabel("time [s]"); ax.legend(fontsize=8, loc="upper left")\n    ax.set_title(f"{name} part: measured output and free-run error", fontsize=9)\nfig.suptitle("Silverbox: free-run simulation of the identified Duffing model")\nfig.tight_layout()'),
    md('The error stays near 1 mV on both test parts, 2 % of the signal; on the arrow test it grows with the\namplitude, where the cubic spring is an approximation of the circuit.\n\n## 3. MultiArm pendulum: free swings, θ = 0 upright\n\nAbsolute angles from the upright, θ = π hanging; arm $i$ with mass $m_i$, centre of mass $a_i$ from its\npivot, pivot-to-pivot length $L_i$ and inertia $I_i$ about its centre of mass; damping from\n$D = \\tfrac12 k_1\\dot\\theta_1^2 + \\tfrac12 k_2(\\dot\\theta_2-\\dot\\theta_1)^2$. A free swing determines the\nequations only up to a common factor, so the masses (and $a_2$), and $g = 9.81$ are fixed (and the\nelbow damping $k_2$, which these swings do not determine, at 0); the comparison with the published\nvalues is made on the combinations the data determine (`jaxlag.models.multiarm.identifiable`). The\nsegments are consecutive pieces of one record, so the fit segments are joined into one experiment and\nfitted by **multiple shooting** (`identification.fit(..., shooting="multiple", polish=False)`: windows\nof 2.3–2.7 s with estimated initial states; a single-shooting polish over 20 s of a chaotic motion would\nthrow the estimate away), observing the angles and the measured angular velocities. Every segment is\nthen simulated from its first measured sample.'),
    code('from functools import partial\n\n@partial(jax.jit, static_argnums=0)\ndef _simulate_segments(system, params, Y0, T):\n    n = system.n\n    return jax.vmap(lambda y0, ts: jaxlag.simulate_core(system, params, y0[:n], y0[n:], ts).q)(Y0, T)\n\ndef segment_rms(system, params, segs):\n    # every segment simulated from its first sample (measured θ, θ̇); RMS angle error per segment and arm\n    P = {k: jnp.asarray(float(v)) for k, v in params.items()}\n    Q = np.asarray(_simulate_segments(system, P, jnp.asarray(np.stack([Y[0] for _, Y in segs])),\n                                      jnp.asarray(np.stack([t for t, _ in segs]))))\n    Y = np.stack([Y[:, :system.n] for _, Y in segs])\n    return np.sqrt(np.mean((Q - Y) ** 2, axis=1)), Q\n\ndef identify_arm(n, train, fixed, free, every, substeps, windows, max_iter=60):\n    system = ma.multiarm(n)\n    pub = ma.PUBLISHED[n]\n    e_list = [equation_error_data(system, t=t, q=Y[:, :n], window=41, order=4) for t, Y in train]\n    ee = fit_equation_error(system, e_list, guess={k: pub[k] for k in free}, fixed=fixed, positive=free)\n    T = np.concatenate([t for t, _ in train]); Y = np.concatenate([Y for _, Y in train])\n    obs = {f"theta{i + 1}": Y[::every, i] for i in range(n)}                  # angles, σ = 1 mrad\n    obs |= {f"theta{i + 1}_dot": Y[::every, n + i] for i in range(n)}         # measured velocities, σ = 50 mrad/s\n    noise = {k: 5e-2 if k.endswith("_dot") else 1e-3 for k in obs}\n    exp = idf.Experiment(t=T[::every], observations=obs, noise=noise)\n    oe = idf.fit(system, exp, guess=ee.guess(), fixed=fixed, shooting="multiple", segments=windows, polish=False,\n                 substeps=substeps, positive=free, max_iter=max_iter, options={"ftol": 1e-7})\n    return system, ee, {**fixed, **oe.params}, oe'),
    code('t0 = time.perf_counter()\nsegs1 = ma.load_segments(1)\npub1 = ma.PUBLISHED[1]\ns1, ee1, oe1, res1 = identify_arm(1, segs1[:2], {"m1": pub1["m1"], "a1": pub1["a1"], "g": 9.81}, ("I1", "k1"),\n                                  every=5, substeps=1, windows=8)\nrms1 = {name: segment_rms(s1, p, segs1)[0][:, 0] for name, p in\n        {"output error": oe1, "equation error": ee1.params, "published": pub1}.items()}\nprint(f"single pendulum ({time.perf_counter() - t0:.0f} s): output error {res1.reason}")\nprint("RMS angle error per segment [mrad] (segments 0, 1 fitted; 2, 3 held out)")\nfor name, r in rms1.items():\n    print(f"  {name:>15}: " + "  ".join(f"{1e3 * v:7.1f}" for v in r) + f"   held-out mean {1e3 * r[2:].mean():.1f}")\nfor name, p in {"output error": oe1, "published": pub1}.items():\n    print(f"  {name:>15}: " + ", ".join(f"{k} = {v:.5g}" for k, v in ma.identifiable(p, 1).items()))'),
    code('t0 = time.perf_counter()\nsegs2 = ma.load_segments(2)\npub2 = ma.PUBLISHED[2]\nfree2 = ("a1", "I1", "k1", "L1", "I2")           # k2 is not determined by these swings: fixed at 0\nfixed2 = {k: pub2[k] for k in ("m1", "m2", "a2")} | {"g": 9.81, "k2": 0.0}\ns2, ee2, oe2, res2 = identify_arm(2, segs2[:8], fixed2, free2, every=10, substeps=2, windows=8)\nprint(f"double pendulum ({time.perf_counter() - t0:.0f} s): output error {res2.reason}")\nsets2 = {"output error": oe2, "equation error": ee2.params, "published": pub2}\nrms2 = {name: segment_rms(s2, p, segs2)[0] for name, p in sets2.items()}\nprint("held-out segments 8-15, mean RMS angle error [mrad], arm 1 / arm 2")\nfor name, r in rms2.items():\n    print(f"  {name:>15}: {1e3 * r[8:, 0].mean():5.2f} / {1e3 * r[8:, 1].mean():5.2f}")\nprint("identifiable combinations (output error | published)")\nc_oe, c_pub = ma.identifiable(oe2, 2), ma.identifiable(pub2, 2)\nfor k in c_pub:\n    print(f"  {k:<40} {c_oe[k]:10.5g} | {c_pub[k]:10.5g}")'),
    code('fig, axes = plt.subplots(2, 2, figsize=(12, 6.5))\nk = 2                                              # a held-out single-pendulum segment\nt_, Y_ = segs1[k]\nfor name, p, ls in (("output error", oe1, "-"), ("published", pub1, ":")):\n    q = segment_rms(s1, p, [segs1[k]])[1][0]\n    axes[0, 0].plot(t_, 1e3 * (q[:, 0] - Y_[:, 0]), ls=ls, lw=1, label=f"{name} parameters")\naxes[0, 0].set_title(f"single pendulum, held-out segment {k}: simulated − measured", fontsize=9)\naxes[0, 0].set_xlabel("time [s]"); axes[0, 0].set_ylabel("theta1 error [mrad]"); axes[0, 0].legend(fontsize=8)\nw = 0.27\nfor j, (name, r) in enumerate(rms1.items()):\n    axes[0, 1].bar(np.arange(4) + (j - 1) * w, 1e3 * r, w, label=name)\naxes[0, 1].set_xticks(range(4)); axes[0, 1].set_xlabel("segment (0, 1 fitted)"); axes[0, 1].set_ylabel("RMS angle error [mrad]")\naxes[0, 1].set_title("single pendulum: every segment from its first sample", fontsize=9); axes[0, 1].legend(fontsize=8)\nk = 8\nt_, Y_ = segs2[k]\nfor name, p, ls in (("output error", oe2, "-"), ("published", pub2, ":")):\n    q = segment_rms(s2, p, [segs2[k]])[1][0]\n    for i in range(2):\n        axes[1, 0].plot(t_, 1e3 * (q[:, i] - Y_[:, i]), color=f"C{i}", ls=ls, lw=1, label=f"theta{i + 1}, {name}")\naxes[1, 0].set_title(f"double pendulum, held-out segment {k}: simulated − measured", fontsize=9)\naxes[1, 0].set_xlabel("time [s]"); axes[1, 0].set_ylabel("angle error [mrad]"); axes[1, 0].legend(fontsize=7)\nfor j, (name, r) in enumerate(rms2.items()):\n    axes[1, 1].bar(np.arange(len(segs2)) + (j - 1) * w, 1e3 * r.mean(axis=1), w, label=name)\naxes[1, 1].set_xticks(range(len(segs2))); axes[1, 1].set_xlabel("segment (0-7 fitted)"); axes[1, 1].set_ylabel("RMS angle error [mrad], mean of arms")\naxes[1, 1].set_title("double pendulum: every segment from its first sample", fontsize=9); axes[1, 1].legend(fontsize=8)\nfig.suptitle("MultiArm pendulum: free swings simulated from the first sample of each segment")\nfig.tight_layout()'),
    md('The single-pendulum published set drifts in phase (its $\\omega_0^2$ is 0.26 % higher than what these\nsegments say), so its error grows to 40–220 mrad over 9 s; the fitted set stays within a few to tens of\nmrad. On the chaotic double pendulum both sets reach 4–10 mrad on the held-out segments, within a few\nper cent of each other; the inertia and gravity ratios agree to better than 0.5 %, the damping ratios\ndo not (viscous damping is a rough model of the bearings, and $k_2$ is not excited enough to be\ndetermined).\n\n## Summary'),
    code('def r2s(p, r):\n    return r2_score(data[r].info["u_raw"], predict_inputs(system, p, data[r]))\n\nrows = [\n    ("DFKI swing-up 154220, R² joint 1/2", "≥ 0.85", "%.3f / %.3f" % tuple(r2s(ee.params, "154220")),\n     "%.3f / %.3f" % tuple(r2s(ref, "154220"))),\n    ("DFKI swing-up 154548, R² joint 1/2", "≥ 0.85", "%.3f / %.3f" % tuple(r2s(ee.params, "154548")),\n     "%.3f / %.3f" % tuple(r2s(ref, "154548"))),\n    ("Silverbox test, free-run RMS", "≤ 1.5 mV", "%.3f mV" % (1e3 * np.sqrt(np.mean(np.subtract(*runs_sb["test"][1:]) ** 2))), "≈ 1 mV (README)"),\n    ("Silverbox arrow, free-run RMS", "≤ 1.5 mV", "%.3f mV" % (1e3 * np.sqrt(np.mean(np.subtract(*runs_sb["arrow"][1:]) ** 2))), "-"),\n    ("MultiArm single, held-out RMS", "-", "%.1f mrad" % (1e3 * rms1["output error"][2:].mean()),\n     "%.1f mrad" % (1e3 * rms1["published"][2:].mean())),\n    ("MultiArm double, held-out RMS arm 1/2", "-", "%.1f / %.1f mrad" % tuple(1e3 * rms2["output error"][8:].mean(0)),\n     "%.1f / %.1f mrad" % tuple(1e3 * rms2["published"][8:].mean(0))),\n]\nprint(f"{\'figure\':<40}{\'target\':>10}{\'identified here\':>22}{\'published parameters\':>24}")\nfor r in rows:\n    print(f"{r[0]:<40}{r[1]:>10}{r[2]:>22}{r[3]:>24}")\nprint(f"\\nnotebook run time {time.perf_counter() - T_START:.0f} s")'),
]


NOTEBOOKS = {
    "01_cart_pendulum_lagrange": NB01,
    "02_identifying_m1_m2_k_b": NB02,
    "03_batch_identification_and_speed": NB03,
    "04_real_rigs": NB04,
}


# =====================================================================================================
# building
# =====================================================================================================
def make(name: str) -> nbformat.NotebookNode:
    """The notebook ``name`` from its source cells, without outputs."""
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": KERNEL, "display_name": "Python 3", "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    for kind, text in NOTEBOOKS[name]:
        nb.cells.append(nbformat.v4.new_markdown_cell(text) if kind == "markdown" else nbformat.v4.new_code_cell(text))
    for i, cell in enumerate(nb.cells):          # stable ids, so rebuilding does not churn the files
        cell["id"] = f"{name[:2]}-{i:02d}"
    return nb


def execute(nb: nbformat.NotebookNode, timeout_s: float = TIMEOUT_S) -> nbformat.NotebookNode:
    """Run ``nb`` top to bottom in a fresh ``python3`` kernel with working directory ``notebooks/``.

    ``timeout_s`` bounds the whole notebook (each cell gets the time that is left). A cell error raises
    ``nbclient.exceptions.CellExecutionError``.
    """
    client = _DeadlineClient(nb, budget_s=timeout_s, kernel_name=KERNEL, record_timing=False,
                             resources={"metadata": {"path": str(HERE)}})
    client.execute()
    return nb


class _DeadlineClient(NotebookClient):
    """nbclient's per-cell ``timeout`` turned into a budget for the whole notebook."""

    def __init__(self, nb, budget_s: float, **kw):
        super().__init__(nb, timeout=int(budget_s), **kw)
        self._deadline = time.monotonic() + budget_s

    async def async_execute_cell(self, cell, cell_index, execution_count=None, store_history=True):
        self.timeout = max(1, int(self._deadline - time.monotonic()))
        return await super().async_execute_cell(cell, cell_index, execution_count, store_history)


def write_atomic(nb: nbformat.NotebookNode, path: Path) -> None:
    """Validate and write ``nb`` through a temporary sibling file and ``os.replace``."""
    nbformat.validate(nb)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".ipynb.tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            nbformat.write(nb, fh)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def select(names: list[str]) -> list[str]:
    if not names:
        return list(NOTEBOOKS)
    chosen = []
    for n in names:
        n = Path(n).stem
        hits = [k for k in NOTEBOOKS if k == n] or [k for k in NOTEBOOKS if k.startswith(n)]
        if len(hits) != 1:
            raise SystemExit(f"build.py: {n!r} matches {hits or 'no notebook'}; choose from {list(NOTEBOOKS)}")
        chosen.append(hits[0])
    return chosen


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Write, execute and store the jaxlag notebooks (with outputs).")
    ap.add_argument("names", nargs="*", help="notebook names or unique prefixes (default: all)")
    ap.add_argument("--no-execute", action="store_true", help="write the sources only, without outputs")
    ap.add_argument("--timeout", type=float, default=TIMEOUT_S, help=f"seconds per notebook (default {TIMEOUT_S})")
    args = ap.parse_args(argv)
    for name in select(args.names):
        nb = make(name)
        path = HERE / f"{name}.ipynb"
        if not args.no_execute:
            t0 = time.perf_counter()
            print(f"executing {path.name} ...", flush=True)
            execute(nb, args.timeout)
            print(f"  done in {time.perf_counter() - t0:.1f} s", flush=True)
        write_atomic(nb, path)
        print(f"wrote {path}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
