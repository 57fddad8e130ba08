# %% [markdown]
# # Cart and pendulum by the Lagrange method
#
# *After the MIT 2.003 recitation "Cart and Pendulum, Lagrange Method".*
#
# A cart of mass $m_1$ rolls on a horizontal track. It is tied to the wall by a spring $k$ and a dashpot
# $b$. A uniform slender rod of mass $m_2$ and length $l$ hangs from a frictionless pin on the cart. A
# horizontal force $F_1$ pushes the cart and a horizontal force $F_2$ acts at the tip of the rod.
#
# Two generalized coordinates describe the configuration: the cart position $x$ (m, spring relaxed at
# $x=0$) and the rod angle $\theta$ (rad, from hanging straight down). In this notebook we
#
# 1. write the energies $T$, $V$ and the Rayleigh dissipation $D$ as plain JAX functions,
# 2. let automatic differentiation produce the equations of motion $M(q)\,\ddot q = f(q,\dot q,t)$,
# 3. compare them, term by term, with the derivation by hand — including the generalized forces from
#    virtual work and their units,
# 4. simulate, and check the energy balance: conserved without damping, and with damping the energy lost
#    equals the work dissipated in the dashpot, $\int b\,\dot x^2\,dt$.

# %%
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import jaxlag  # importing jaxlag switches on float64 in JAX

plt.rcParams.update({"figure.dpi": 100, "axes.grid": True, "grid.alpha": 0.3})
params = {"m1": 1.0, "m2": 0.5, "k": 20.0, "b": 0.3, "l": 0.8, "g": 9.81}
units = {
    "m1": "kg",
    "m2": "kg",
    "k": "N/m",
    "b": "N s/m",
    "l": "m",
    "g": "m/s^2",
    "x": "m",
    "theta": "rad",
    "F1": "N",
    "F2": "N",
}


# %% [markdown]
# ## 1. Kinematics and energies
#
# The rod's centre of mass $G$ sits half way down the rod,
#
# $$ r_G = \begin{pmatrix} x + \tfrac{l}{2}\sin\theta \\ -\tfrac{l}{2}\cos\theta \end{pmatrix}, \qquad
#    v_G = \dot r_G = \begin{pmatrix} \dot x + \tfrac{l}{2}\dot\theta\cos\theta \\
#    \tfrac{l}{2}\dot\theta\sin\theta \end{pmatrix}. $$
#
# The kinetic energy is the cart's translation, the rod's translation of $G$ and its rotation about $G$
# ($I_G = m_2 l^2/12$ for a uniform slender rod); the potential energy is the spring plus the rod's
# weight; the dashpot enters through the Rayleigh dissipation function:
#
# $$ T = \tfrac12 m_1\dot x^2 + \tfrac12 m_2\, v_G\!\cdot v_G + \tfrac12\,\tfrac{m_2 l^2}{12}\,\dot\theta^2, \qquad
#    V = \tfrac12 k x^2 + m_2 g\,\tfrac{l}{2}\,(1-\cos\theta), \qquad
#    D = \tfrac12 b\,\dot x^2 . $$
#
# These three lines are the whole model. In JAX they read exactly the same:


# %%
def kinetic(q, qd, p):
    x, th = q
    xd, thd = qd
    vG = jnp.stack([xd + 0.5 * p["l"] * thd * jnp.cos(th), 0.5 * p["l"] * thd * jnp.sin(th)])
    return 0.5 * p["m1"] * xd**2 + 0.5 * p["m2"] * vG @ vG + 0.5 * p["m2"] * p["l"] ** 2 / 12 * thd**2


def potential(q, p):
    return 0.5 * p["k"] * q[0] ** 2 + p["m2"] * p["g"] * 0.5 * p["l"] * (1 - jnp.cos(q[1]))


def dissipation(q, qd, p):
    return 0.5 * p["b"] * qd[0] ** 2


# %% [markdown]
# The applied forces are given where they act: $F_1$ at the cart, $r_1 = (x, 0)$, and $F_2$ at the rod's
# tip, $r_{tip} = (x + l\sin\theta,\ -l\cos\theta)$, both horizontal. A `jaxlag.PointForce` holds a point
# $r(q)$ and a force $F(t, q, \dot q, u)$; jaxlag turns it into generalized forces by virtual work,
# $Q = (\partial r/\partial q)^{\mathsf T} F$ (section 3).


# %%
def cart_point(q, p):
    return jnp.stack([q[0], jnp.zeros_like(q[0])])


def tip_point(q, p):
    return jnp.stack([q[0] + p["l"] * jnp.sin(q[1]), -p["l"] * jnp.cos(q[1])])


def horizontal(channel):
    # a horizontal force whose magnitude is input channel `channel` (u = [F1, F2])
    return lambda t, q, qd, p, u: jnp.stack([u[channel], jnp.zeros_like(u[channel])])


system = jaxlag.LagrangianSystem(
    kinetic=kinetic,
    potential=potential,
    dissipation=dissipation,
    forces=[
        jaxlag.PointForce(point=cart_point, force=horizontal(0), name="F1 at the cart"),
        jaxlag.PointForce(point=tip_point, force=horizontal(1), name="F2 at the rod tip"),
    ],
    coordinates=("x", "theta"),
    inputs=("F1", "F2"),
    parameters=params,
    units=units,
    name="cart and pendulum",
)
system  # noqa: B018 (the notebook displays the system)

# %%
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
ax.annotate(
    "",
    xy=(cart_xy[0] + 0.15, 0.13),
    xytext=(cart_xy[0] - 0.15, 0.13),
    arrowprops={"arrowstyle": "-|>", "color": "C0", "lw": 2},
)
ax.annotate(
    "", xy=(tip_xy[0] + 0.3, tip_xy[1]), xytext=tip_xy, arrowprops={"arrowstyle": "-|>", "color": "C3", "lw": 2}
)
ax.plot([], [], "-", color="C0", lw=2, label="$F_1$ on the cart")
ax.plot([], [], "-", color="C3", lw=2, label="$F_2$ at the tip")
ax.plot([cart_xy[0], cart_xy[0]], [0, -0.75], "k:", lw=1)
ax.axvline(-0.6, color="k", lw=3)
ax.set(
    xlim=(-0.7, 1.2),
    ylim=(-0.8, 0.22),
    aspect="equal",
    xlabel="horizontal position [m]",
    ylabel="vertical position [m]",
    title=r"configuration $x = 0.25$ m, $\theta = 0.6$ rad",
)
ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=9)
plt.show()


# %% [markdown]
# ## 2. Lagrange's equations by hand, and by autodiff
#
# Lagrange's equations with non-conservative generalized forces $Q_j$ are
#
# $$ \frac{d}{dt}\frac{\partial L}{\partial \dot q_j} - \frac{\partial L}{\partial q_j} = Q_j ,
#    \qquad L = T - V . $$
#
# **By hand.** Expanding $v_G\cdot v_G$ gives
# $$ T = \tfrac12(m_1+m_2)\,\dot x^2 + \tfrac12 m_2 l\,\dot x\dot\theta\cos\theta
#        + \tfrac12\,\tfrac{m_2 l^2}{3}\,\dot\theta^2 $$
# (the $m_2 l^2/3$ is the parallel-axis theorem: $m_2l^2/12 + m_2 (l/2)^2$). Then, coordinate by coordinate:
#
# $$ \begin{aligned}
# x:\quad & \frac{\partial L}{\partial \dot x} = (m_1+m_2)\dot x + m_2\tfrac{l}{2}\dot\theta\cos\theta, \qquad
#           \frac{\partial L}{\partial x} = -kx, \\
#         & \frac{d}{dt}\frac{\partial L}{\partial \dot x} = (m_1+m_2)\ddot x
#           + m_2\tfrac{l}{2}\left(\ddot\theta\cos\theta - \dot\theta^2\sin\theta\right), \\[4pt]
# \theta:\quad & \frac{\partial L}{\partial \dot \theta} = m_2\tfrac{l}{2}\dot x\cos\theta
#           + \tfrac{m_2l^2}{3}\dot\theta,
#           \qquad \frac{\partial L}{\partial \theta} = -m_2\tfrac{l}{2}\dot x\dot\theta\sin\theta
#           - m_2 g\tfrac{l}{2}\sin\theta, \\
#         & \frac{d}{dt}\frac{\partial L}{\partial \dot \theta} = m_2\tfrac{l}{2}
#           \left(\ddot x\cos\theta - \dot x\dot\theta\sin\theta\right) + \tfrac{m_2l^2}{3}\ddot\theta .
# \end{aligned} $$
#
# In the $\theta$ equation the two $\dot x\dot\theta\sin\theta$ terms cancel. The equations of motion:
#
# $$ (m_1+m_2)\,\ddot x + m_2\tfrac{l}{2}\left(\ddot\theta\cos\theta - \dot\theta^2\sin\theta\right) + k x = Q_x $$
# $$ \tfrac{m_2 l^2}{3}\,\ddot\theta + m_2\tfrac{l}{2}\,\ddot x\cos\theta + m_2 g\tfrac{l}{2}\sin\theta = Q_\theta $$
#
# or, in the form $M(q)\,\ddot q = f$,
#
# $$ \underbrace{\begin{pmatrix} m_1+m_2 & m_2\tfrac{l}{2}\cos\theta \\
#                                m_2\tfrac{l}{2}\cos\theta & \tfrac{m_2l^2}{3}\end{pmatrix}}_{M(q)}
#    \begin{pmatrix}\ddot x\\ \ddot\theta\end{pmatrix} =
#    \underbrace{\begin{pmatrix} Q_x - kx + m_2\tfrac{l}{2}\dot\theta^2\sin\theta \\
#                                Q_\theta - m_2 g\tfrac{l}{2}\sin\theta \end{pmatrix}}_{f}. $$
#
# The off-diagonal $m_2\frac{l}{2}\cos\theta$ couples the cart and the rod: pushing the cart swings the rod
# and vice versa. $m_2\frac{l}{2}\dot\theta^2\sin\theta$ is the Coriolis-like (centripetal) term: the
# horizontal component of the centripetal force of $G$ moving on its circle, which pulls the cart.
#
# **By autodiff.** jaxlag computes the same objects from $L$ alone:
# $M = \partial^2 L/\partial\dot q^2$ and
# $f = \partial L/\partial q - (\partial^2 L/\partial \dot q\,\partial q)\,\dot q + Q$
# (`system.mass_matrix`, `system.forcing`). Here is the hand result, typed in for comparison:


# %%
def M_hand(q, p):
    c = np.cos(q[..., 1])
    M = np.empty(q.shape[:-1] + (2, 2))
    M[..., 0, 0] = p["m1"] + p["m2"]
    M[..., 0, 1] = M[..., 1, 0] = p["m2"] * p["l"] / 2 * c
    M[..., 1, 1] = p["m2"] * p["l"] ** 2 / 3
    return M


def Q_hand(q, qd, p, u):  # from virtual work, section 3
    return np.stack([u[..., 0] - p["b"] * qd[..., 0] + u[..., 1], u[..., 1] * p["l"] * np.cos(q[..., 1])], axis=-1)


def f_hand(q, qd, p, u):
    x, th, thd = q[..., 0], q[..., 1], qd[..., 1]
    Q = Q_hand(q, qd, p, u)
    return np.stack(
        [
            Q[..., 0] - p["k"] * x + p["m2"] * p["l"] / 2 * thd**2 * np.sin(th),
            Q[..., 1] - p["m2"] * p["g"] * p["l"] / 2 * np.sin(th),
        ],
        axis=-1,
    )


mass_matrix, forcing = jax.jit(system.mass_matrix), jax.jit(system.forcing)  # compile once, call often
q, qd, u = np.array([0.12, 0.7]), np.array([-0.4, 1.9]), np.array([1.5, -0.8])
print("M(q) by autodiff:\n", np.asarray(mass_matrix(q, qd, params)))
print("M(q) by hand:\n", M_hand(q, params))

# %% [markdown]
# **Term by term.** Every term of $f$ belongs to one physical effect. Switch all effects off
# ($k = b = g = 0$, no inputs) and the only thing left is the centripetal term; switch them on one at a time
# and the change in the autodiff forcing is that effect's term:

# %%
off = dict(params, k=0.0, b=0.0, g=0.0)
no_u = np.zeros(2)


def f_auto(p, u=no_u):
    return np.asarray(forcing(0.0, q, qd, p, u))


x_, th_, xd_, thd_ = *q, *qd
m2, l = params["m2"], params["l"]
terms = [
    ("centripetal  m2 (l/2) θ̇² sin θ", f_auto(off), [m2 * l / 2 * thd_**2 * np.sin(th_), 0.0]),
    ("spring       -k x", f_auto(dict(off, k=params["k"])) - f_auto(off), [-params["k"] * x_, 0.0]),
    (
        "gravity      -m2 g (l/2) sin θ",
        f_auto(dict(off, g=params["g"])) - f_auto(off),
        [0.0, -m2 * params["g"] * l / 2 * np.sin(th_)],
    ),
    ("dashpot      -b ẋ", f_auto(dict(off, b=params["b"])) - f_auto(off), [-params["b"] * xd_, 0.0]),
    ("F1 on cart   (F1, 0)", f_auto(off, np.array([u[0], 0.0])) - f_auto(off), [u[0], 0.0]),
    ("F2 at tip    (F2, F2 l cos θ)", f_auto(off, np.array([0.0, u[1]])) - f_auto(off), [u[1], u[1] * l * np.cos(th_)]),
]
print(f"{'term':34s} {'autodiff: x row':>16s} {'θ row':>10s} {'hand: x row':>13s} {'θ row':>10s}")
for name, auto, hand in terms:
    auto = auto + 0.0  # print -0.0 as 0.0
    print(f"{name:34s} {auto[0]:16.8f} {auto[1]:10.6f} {hand[0]:13.8f} {hand[1]:10.6f}")
total = f_auto(params, u)
print(
    f"{'sum = f (all effects on)':34s} {total[0]:16.8f} {total[1]:10.6f} "
    f"{f_hand(q, qd, params, u)[0]:13.8f} {f_hand(q, qd, params, u)[1]:10.6f}"
)

# %% [markdown]
# **At random states.** One state proves little. Draw 2000 random states, velocities, inputs *and*
# parameter sets, evaluate the autodiff $M$ and $f$ with `jax.vmap`, and compare with the hand formulas:

# %%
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

# %% [markdown]
# Both agree to rounding ($10^{-16}$–$10^{-15}$): autodiff reproduces the hand derivation, Coriolis-like and
# coupling terms included. (The library's ready-made model `jaxlag.models.cart_pendulum()` is the same
# system.)
#
# ## 3. Generalized forces by virtual work, and their units
#
# A force $F_j$ acting at a point $r_j(q)$ does virtual work $\delta W = F_j\cdot\delta r_j =
# F_j\cdot\frac{\partial r_j}{\partial q}\,\delta q$, so it contributes $Q = (\partial r_j/\partial q)^{\mathsf T} F_j$.
# For the rod tip
#
# $$ \frac{\partial r_{tip}}{\partial q} = \begin{pmatrix} 1 & l\cos\theta \\ 0 & l\sin\theta \end{pmatrix}
#    \quad\text{(columns: } \partial/\partial x \text{ dimensionless},\ \partial/\partial\theta \text{ in m/rad)}, $$
#
# so with $F_2 = (F_2, 0)$: $Q^{(2)} = (F_2,\ F_2\,l\cos\theta)$. The cart force gives $Q^{(1)} = (F_1, 0)$,
# and the dashpot, through $-\partial D/\partial\dot q$, gives $(-b\dot x, 0)$. In total
#
# $$ Q_x = F_1 - b\dot x + F_2 \ \ [\mathrm{N}], \qquad Q_\theta = F_2\, l\cos\theta \ \ [\mathrm{N\,m}]. $$
#
# $Q_x\,\delta x$ and $Q_\theta\,\delta\theta$ are both work (J): since $\theta$ is an angle (rad,
# dimensionless), $Q_\theta$ must be a torque. The autodiff Jacobian and generalized forces:

# %%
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

# %% [markdown]
# **Units, checked by the computer.** Change the units of mass, length and time — every quantity of
# dimension $\mathrm{M}^a\mathrm{L}^b\mathrm{T}^c$ is multiplied by $\mu^a\lambda^b\tau^c$ — and evaluate the
# same autodiff functions again. A result scales by its own dimension, so the exponents can be read off
# from the ratios. ($\theta$ is dimensionless, $\dot\theta$ is $\mathrm{T}^{-1}$.)

# %%
DIM = {"m1": (1, 0, 0), "m2": (1, 0, 0), "k": (1, 0, -2), "b": (1, 0, -1), "l": (0, 1, 0), "g": (0, 1, -2)}
DIM_Q, DIM_QD, DIM_U = [(0, 1, 0), (0, 0, 0)], [(0, 1, -1), (0, 0, -1)], [(1, 1, -2), (1, 1, -2)]


def scale(dims, factors):
    return np.prod(np.asarray(factors) ** np.asarray(dims), axis=-1)


def evaluate(factors):
    p = {name: value * scale(DIM[name], factors) for name, value in params.items()}
    qs, qds, us = q * scale(DIM_Q, factors), qd * scale(DIM_QD, factors), u * scale(DIM_U, factors)
    Q, J, M = gen_forces(0.0, qs, qds, p, us), tip_jacobian(qs, p), mass_matrix(qs, qds, p)
    return {
        "Q_x": Q[0],
        "Q_theta": Q[1],
        "∂r_tip/∂x (horizontal)": J[0, 0],
        "∂r_tip/∂theta (horizontal)": J[0, 1],
        "M_xx": M[0, 0],
        "M_x,theta": M[0, 1],
        "M_theta,theta": M[1, 1],
    }


base = evaluate((1.0, 1.0, 1.0))
scaled = [evaluate(f) for f in ((2.0, 1.0, 1.0), (1.0, 2.0, 1.0), (1.0, 1.0, 2.0))]
print(f"{'quantity':28s} {'kg':>4s} {'m':>4s} {'s':>4s}   units")
for name in base:
    e = [round(float(np.log2(s[name] / base[name])), 6) for s in scaled]
    unit = " ".join(f"{b}^{int(x)}" if x != 1 else b for b, x in zip(("kg", "m", "s"), e, strict=True) if x != 0)
    named = {"kg m s^-2": " = N", "kg m^2 s^-2": " = N m"}.get(unit, "")
    print(f"{name:28s} {e[0]:4.0f} {e[1]:4.0f} {e[2]:4.0f}   {unit or '1 (dimensionless)'}{named}")

# %% [markdown]
# $Q_x$ comes out in kg m s⁻² = N and $Q_\theta$ in kg m² s⁻² = N·m; the tip Jacobian's $\theta$ column
# carries the metre that turns a force into a torque. The mass matrix has kg, kg·m and kg·m² entries, as
# it must for $M\ddot q$ to match $f$ row by row.
#
# ## 4. Simulation
#
# `jaxlag.simulate` integrates $M(q)\ddot q = f$ (RK4 by default, jit-compiled). A multisine push on the
# cart ($F_1$, known input samples) with the rod released at $\theta_0 = 0.5$ rad:

# %%
ts = np.linspace(0.0, 10.0, 1001)
F1 = np.asarray(jaxlag.multisine(ts, amplitude=2.0))
inputs = np.stack([F1, np.zeros_like(F1)], axis=1)
traj = jaxlag.simulate(system=system, params=params, q0=np.array([0.0, 0.5]), qd0=np.zeros(2), ts=ts, inputs=inputs)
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

# %% [markdown]
# ## 5. Energy balance
#
# The mechanical energy is $E = \dot q\cdot\partial L/\partial\dot q - L = T + V$. From Lagrange's equations
# its rate of change is the power of the non-conservative generalized forces,
#
# $$ \frac{dE}{dt} = Q\cdot\dot q = \underbrace{F_1\dot x + F_2\,\dot x_{tip}}_{P_{in}\ \text{(input power)}}
#    - \underbrace{b\,\dot x^2}_{P_{diss}\ \text{(dissipated power)}}, \qquad
#    E(t) - E(0) = W_{in}(t) - W_{diss}(t), \quad W = \int_0^t P\,dt' , $$
#
# where $\dot x_{tip} = \dot x + l\cos\theta\,\dot\theta$ is the horizontal velocity of the rod's tip.
#
# `jaxlag.energy_balance(system, params, traj, inputs)` evaluates all of it at the samples of a trajectory:
# $E$ (`system.energy`), the powers ($P_{diss} = \dot q\cdot\partial D/\partial\dot q$ from
# `system.dissipated_power`; $P_{in}$ from the generalized forces of the point forces), the two works
# accumulated from the samples, and the **balance residual** $E(t) - E(0) + W_{diss}(t) - W_{in}(t)$, which is
# zero for the exact motion. The works use the corrected trapezoid rule
# $\Delta W = \tfrac h2 (P_i + P_{i+1}) + \tfrac{h^2}{12}(\dot P_i - \dot P_{i+1})$, with $\dot P$ by autodiff
# along the motion: fourth order, like RK4, so what the residual shows is the simulation's own error.
#
# Three motions, each 10 s with 10 ms RK4 steps: (1) $b = 0$ and no force, where $E$ must be constant;
# (2) $b = 1$ N s/m and no force, where the energy lost must equal the dissipated work; (3) the forced motion
# of section 4 ($b = 0.3$ N s/m, multisine $F_1$), where the change of $E$ must equal input minus dissipated work.

# %%
q0_e, qd0_e = np.array([0.1, 1.0]), np.zeros(2)
p_cons, p_damp = dict(params, b=0.0), dict(params, b=1.0)
tr_cons = jaxlag.simulate(system=system, params=p_cons, q0=q0_e, qd0=qd0_e, ts=ts)
tr_damp = jaxlag.simulate(system=system, params=p_damp, q0=q0_e, qd0=qd0_e, ts=ts)
balances = {
    "b = 0, no force": jaxlag.energy_balance(system, p_cons, tr_cons),
    "b = 1 N s/m, no force": jaxlag.energy_balance(system, p_damp, tr_damp),
}
balances["b = 0.3 N s/m, forced by F1"] = jaxlag.energy_balance(system, params, traj, inputs=inputs)  # section 4

print(
    f"{'motion':30s} {'E(0) [J]':>9s} {'E(T)-E(0) [J]':>14s} {'W_in(T) [J]':>12s} {'W_diss(T) [J]':>14s} "
    f"{'max |residual| [J]':>19s}"
)
for label, bal in balances.items():
    print(
        f"{label:30s} {bal.energy[0]:9.6f} {bal.energy[-1] - bal.energy[0]:14.6g} {bal.input_work[-1]:12.6g} "
        f"{bal.dissipated_work[-1]:14.6g} {np.max(np.abs(bal.residual)):19.2e}"
    )

damped = balances["b = 1 N s/m, no force"]
trapezoid = jaxlag.energy_balance(system, p_damp, tr_damp, quadrature="trapezoid")
print(
    f"\nb = 1, the same samples with the plain trapezoid rule (second order): max |residual| = "
    f"{np.max(np.abs(trapezoid.residual)):.2e} J"
)

# %%
fig, axes = plt.subplots(2, 2, figsize=(13, 7.5))
cons, forced = balances["b = 0, no force"], balances["b = 0.3 N s/m, forced by F1"]
ax = axes[0, 0]
ax.plot(ts, cons.energy - cons.energy[0], label="$E(t) - E(0)$, RK4, 10 ms steps")
ax.set(
    xlabel="time $t$ [s]",
    ylabel="$E(t) - E(0)$ [J]",
    title=f"$b = 0$, no force: $E(0)$ = {cons.energy[0]:.4f} J conserved",
)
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
ax.set(
    xlabel="time $t$ [s]",
    ylabel=r"$|E(t) - E(0) + W_{diss} - W_{in}|$ [J]",
    title="balance residual",
    ylim=(1e-13, None),
)
for a in axes.flat:
    a.legend(loc="best", fontsize=8)
plt.tight_layout()
plt.show()

# %% [markdown]
# Without damping or force the energy is constant to about $10^{-7}$ of its value (RK4's error, which
# falls as $h^4$ with the step $h$; `tests/test_energy.py` measures the order). With damping the energy lost
# lies on the dissipated work, and under the push the energy follows input minus dissipated work, to
# $\sim 10^{-7}$ J out of 1 J in every case. The plain trapezoid rule on the same samples leaves a residual
# a few hundred times larger: its own quadrature error, not the simulation's.
#
# **What to take away.** Three short energy functions and two point forces are the entire model. Automatic
# differentiation gives the mass matrix, the Coriolis-like and coupling terms and the generalized forces that
# the hand derivation gives — at every state, in the right units — and the simulated motion respects the
# energy balance the physics demands. Notebook 02 turns the question around: given measured motion, what are
# $m_1$, $m_2$, $k$ and $b$?
