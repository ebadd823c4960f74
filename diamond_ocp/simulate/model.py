"""The Diamond as a MuJoCo model: MJCF text, plan states, inverse dynamics.

Plane x–y of MuJoCo's world frame is the robot's plane (x right, y up), every hinge turns
about z and gravity is (0, −g, 0), so MuJoCo's coordinates are the project's. The model is a
tree closed by two loop constraints:

    world ─ arm1 (hinge θ1 at A1) ─ rod1 (hinge φ1 at B1)      C1: end of rod1 ≡ platform + (e_p, 0)
    world ─ arm2 (hinge θ2 at A2) ─ rod2 (hinge φ2 at B2)      C2: end of rod2 ≡ platform − (e_p, 0)
    world ─ platform (slides x, y)

six degrees of freedom, four loop equations (two ``connect`` equality constraints in the
plane), two left: θ1, θ2, driven by two motors. The rod stands for the distal parallelogram:
the platform has no rotational freedom, so it only translates, as with the parallelogram.

Mass model (the project's lumped model, exactly):

* arm i: inertia I_arm about its joint axis, gravity moment m_arm·l_c. The arm body holds a
  point-like mass m at distance L with m·L = m_arm·l_c (the gravity moment) and a rotational
  inertia I_arm − m·L² about its centre of mass; normally m = m_arm and L = l_c, a shorter
  lever with a larger mass where m_arm·l_c² would exceed I_arm/2 (same gravity, inertia).
* rod i: the distal parallelogram, m_dist/2 at its elbow end B_i (the lumped elbow mass).
* the mass moving with the platform, M = m_platform + m_payload + m_dist (the lumped
  model's platform with the parallelograms' platform halves): a quarter at each rod's
  platform end C_i, which moves exactly like the platform (C_i = r + const), and half in the
  platform body (see distal_masses: the same dynamics, and the loop constraints stay stiff
  because no body in a loop is nearly massless).

Bodies MuJoCo needs a positive mass for get at least MIN_MASS (1e-6 kg, only for a config
with zero masses); the tiny rotational inertias (EPS_INERTIA) sit on axes no joint turns
about, except a rod without elbow mass (m_dist = 0), which keeps 1e-9 kg m² about its hinge
(~1e-8 τ_max).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

SIGMA = (1.0, -1.0)          # chain 1 is the right chain
MIN_MASS = 1e-6              # kg, floor for a body MuJoCo must see as massive
EPS_INERTIA = 1e-9           # kg m^2, inertia on axes no joint turns about
JOINTS = ("theta1", "phi1", "theta2", "phi2", "x", "y")


@dataclass(frozen=True)
class Numerics:
    """MuJoCo settings of the replay.

    timestep [s]: upper bound of the physics step (each controller period is cut into equal
    steps no longer than this). integrator: "RK4" (4th order; the loops have no contacts or
    damping that would call for "implicit"). solref/solimp: the loop constraints'
    reference time constant [s] and damping ratio, and impedance; a time constant of
    2 timesteps (MuJoCo's lower bound) and an impedance of 0.9999 make them nearly hard.
    """

    timestep: float = 1e-4
    integrator: str = "RK4"
    solref: tuple[float, float] = (2e-4, 1.0)
    solimp: tuple[float, float, float] = (0.9999, 0.9999, 0.001)
    tolerance: float = 1e-12
    iterations: int = 100
    rod_share: float | None = None   # see distal_masses


def _f(x: float) -> str:
    return repr(float(x))


def _vec(*xs) -> str:
    return " ".join(_f(x) for x in xs)


def arm_masses(robot) -> tuple[float, float, float]:
    """(m, L, I_com) of an arm body with gravity moment m_arm·l_c and inertia I_arm."""
    moment = robot.m_arm * robot.l_c
    if moment <= 0.0:
        return max(robot.m_arm, MIN_MASS), 0.0, robot.I_arm
    m, L = robot.m_arm, robot.l_c
    if m * L * L > 0.5 * robot.I_arm:   # keep I_com ≥ I_arm / 2 > 0
        L = 0.5 * robot.I_arm / moment
        m = moment / L
    return m, L, robot.I_arm - m * L * L


def distal_masses(robot, rod_share=None) -> tuple[float, float, float]:
    """(m_B, m_C, m_P) [kg]: each rod's mass at its elbow end and at its platform end, and
    the platform body's mass.

    The lumped model puts m_dist/2 at each elbow (m_B) and M = m_platform + m_payload +
    m_dist on the platform. The rods' platform ends move exactly like the platform, so any
    split of M between them and the platform body is the same robot: each rod end gets
    ``rod_share``·M (default 1/4), the platform body the rest. Measured: shares from 0.02 to
    0.4 keep the loops closed to 1–2 nm on the battery robot; what must not happen is a
    nearly massless body at either side of a loop (a massless rod end or platform lets
    MuJoCo's soft constraints drift by ~0.1 mm), which the even split avoids for any masses.
    """
    M = robot.m_platform + robot.m_payload + robot.m_dist
    share = 0.25 if rod_share is None else float(rod_share)
    if not 0 < share < 0.5:
        raise ValueError(f"rod_share = {rod_share!r}: must be in (0, 0.5)")
    m_B = 0.5 * robot.m_dist
    m_C = share * M
    m_P = M - 2 * m_C
    return m_B, max(m_C, MIN_MASS), max(m_P, MIN_MASS)


def _tag(element: str, /, **attrs) -> str:
    """<element key="value" .../> with numbers and tuples of numbers written exactly."""
    def text(v):
        if isinstance(v, (tuple, list)):
            return _vec(*v)
        return _f(v) if isinstance(v, float) else str(v)

    return f"<{element} " + " ".join(f'{k}="{text(v)}"' for k, v in attrs.items()) + "/>"


def mjcf(robot, numerics: Numerics = Numerics(), visual: bool = True) -> str:
    """The MJCF text of the Diamond of ``robot`` (a config Robot).

    visual: add geoms (no mass, no contacts) and a white sky for the renderer.
    """
    rb = robot
    n = numerics
    m_arm, L, I_arm_com = arm_masses(rb)
    m_B, m_C, platform_mass = distal_masses(rb, n.rod_share)
    rod_mass = m_B + m_C
    rod_com = m_C * rb.l2 / rod_mass
    # two point masses m_B at the rod's origin, m_C at its end: m_B m_C/(m_B + m_C) l2² about
    # the centre of mass, for the axes across the rod (z is the hinge's)
    rod_I = max(m_B * m_C / rod_mass * rb.l2**2, EPS_INERTIA)
    eps = EPS_INERTIA

    def geom(**kw):
        return _tag("geom", **kw, contype=0, conaffinity=0, group=1) if visual else ""

    chains = []
    for i, sigma in enumerate(SIGMA, 1):
        chains.append(f"""
    <body name="arm{i}" pos="{_vec(sigma * rb.e_base, 0, 0)}">
      {_tag("joint", name=f"theta{i}", type="hinge", axis=(0, 0, 1))}
      {_tag("inertial", pos=(L, 0, 0), mass=m_arm, diaginertia=(I_arm_com,) * 3)}
      {geom(type="capsule", fromto=(0, 0, 0, rb.l1, 0, 0), size=0.012, rgba="0.85 0.45 0.15 1")}
      <body name="rod{i}" pos="{_vec(rb.l1, 0, 0)}">
        {_tag("joint", name=f"phi{i}", type="hinge", axis=(0, 0, 1))}
        {_tag("inertial", pos=(rod_com, 0, 0), mass=rod_mass, diaginertia=(eps, rod_I, rod_I))}
        {geom(type="capsule", fromto=(0, 0, 0, rb.l2, 0, 0), size=0.005, rgba="0.3 0.5 0.8 1")}
        {_tag("site", name=f"rod{i}_end", pos=(rb.l2, 0, 0))}
      </body>
    </body>""")
    equality = "\n".join(
        "    " + _tag("connect", name=f"loop{i}", site1=f"rod{i}_end", site2=f"platform_c{i}",
                      solref=n.solref, solimp=n.solimp) for i in (1, 2))
    visual_xml = f"""
  <asset>
    {_tag("texture", name="sky", type="skybox", builtin="flat", rgb1="1 1 1", rgb2="1 1 1",
          width=8, height=8)}
  </asset>
  <visual>
    <global offwidth="640" offheight="640"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.5 0.5 0.5"/>
  </visual>""" if visual else ""
    base = geom(type="box", pos=(0, 0.02, 0), size=(rb.e_base + 0.03, 0.02, 0.01),
                rgba="0.4 0.4 0.4 1")
    return f"""<mujoco model="diamond">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{_f(n.timestep)}" integrator="{n.integrator}" gravity="{_vec(0, -rb.g, 0)}"
          solver="Newton" tolerance="{_f(n.tolerance)}" iterations="{n.iterations}"
          jacobian="dense">
    <flag contact="disable"/>
  </option>{visual_xml}
  <worldbody>
    {base}{"".join(chains)}
    <body name="platform">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      {_tag("inertial", pos=(0, 0, 0), mass=platform_mass, diaginertia=(eps,) * 3)}
      {geom(type="box", size=(rb.e_platform + 0.01, 0.008, 0.01), rgba="0.2 0.6 0.3 1")}
      {_tag("site", name="platform_c1", pos=(rb.e_platform, 0, 0))}
      {_tag("site", name="platform_c2", pos=(-rb.e_platform, 0, 0))}
    </body>
  </worldbody>
  <equality>
{equality}
  </equality>
  <actuator>
    <motor name="motor1" joint="theta1" gear="1"/>
    <motor name="motor2" joint="theta2" gear="1"/>
  </actuator>
</mujoco>
"""


@dataclass(frozen=True)
class PlanStates:
    """Full MuJoCo states (qpos, qvel, qacc), each (n, 6) in JOINTS order, of plan rows."""

    qpos: np.ndarray
    qvel: np.ndarray
    qacc: np.ndarray


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def plan_states(robot, columns) -> PlanStates:
    """The rods' angles, rates and accelerations that go with the plan's rows.

    From the joint columns (q, qd, qdd) the elbows B_i, from the platform columns (x … ay)
    the platform joints C_i; the rod's absolute angle ψ_i is the direction of C_i − B_i and
    φ_i = ψ_i − θ_i its hinge angle. With u = (cos ψ, sin ψ): ψ̇ = u × (v_C − v_B)/l2 and
    ψ̈ = u × (a_C − a_B)/l2 (the centripetal part is along u).
    """
    rb = robot
    c = columns
    n = len(c["t"])
    qpos = np.empty((n, 6))
    qvel = np.empty((n, 6))
    qacc = np.empty((n, 6))
    r = np.column_stack([c["x"], c["y"]])
    v = np.column_stack([c["vx"], c["vy"]])
    a = np.column_stack([c["ax"], c["ay"]])
    for i, sigma in enumerate(SIGMA):
        th, thd, thdd = c[f"q{i + 1}"], c[f"qd{i + 1}"], c[f"qdd{i + 1}"]
        u_th = np.column_stack([np.cos(th), np.sin(th)])
        n_th = np.column_stack([-np.sin(th), np.cos(th)])
        B = np.array([sigma * rb.e_base, 0.0]) + rb.l1 * u_th
        vB = rb.l1 * thd[:, None] * n_th
        aB = rb.l1 * (thdd[:, None] * n_th - (thd**2)[:, None] * u_th)
        C = r + np.array([sigma * rb.e_platform, 0.0])
        d = C - B
        psi = np.arctan2(d[:, 1], d[:, 0])
        u = np.column_stack([np.cos(psi), np.sin(psi)])
        psid = _cross(u, v - vB) / rb.l2
        psidd = _cross(u, a - aB) / rb.l2
        phi = np.angle(np.exp(1j * (psi - th)))  # wrapped to (−π, π]
        qpos[:, 2 * i], qvel[:, 2 * i], qacc[:, 2 * i] = th, thd, thdd
        qpos[:, 2 * i + 1], qvel[:, 2 * i + 1], qacc[:, 2 * i + 1] = phi, psid - thd, psidd - thdd
    qpos[:, 4:], qvel[:, 4:], qacc[:, 4:] = r, v, a
    return PlanStates(qpos, qvel, qacc)


class MujocoDiamond:
    """A compiled MuJoCo model of one robot, with its joint indices and loop Jacobians."""

    def __init__(self, robot, numerics: Numerics = Numerics(), visual: bool = True):
        from ._mujoco import require_mujoco

        mujoco = require_mujoco()

        self.robot = robot
        self.numerics = numerics
        self.xml = mjcf(robot, numerics, visual=visual)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in JOINTS]
        self.qpos_index = np.array([m.jnt_qposadr[j] for j in jid])
        self.dof_index = np.array([m.jnt_dofadr[j] for j in jid])
        self.actuated = self.dof_index[[0, 2]]           # θ1, θ2
        self.others = self.dof_index[[1, 3, 4, 5]]       # φ1, φ2, x, y
        self._site = {name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
                      for name in ("rod1_end", "rod2_end", "platform_c1", "platform_c2")}

    # --- state ----------------------------------------------------------------------------

    def set_state(self, qpos, qvel, data=None) -> None:
        """Write a state given in JOINTS order (6,) into MuJoCo's qpos and qvel."""
        d = self.data if data is None else data
        d.qpos[self.qpos_index] = qpos
        d.qvel[self.dof_index] = qvel

    def loop_residual(self, data=None) -> np.ndarray:
        """C_i(rod) − C_i(platform) in the plane, (2, 2) [m]; needs the kinematics done."""
        d = self.data if data is None else data
        s = self._site
        return np.array([d.site_xpos[s[f"rod{i}_end"], :2] - d.site_xpos[s[f"platform_c{i}"], :2]
                         for i in (1, 2)])

    def loop_jacobian(self, data=None) -> np.ndarray:
        """∂(loop residual)/∂(velocities), (4, nv): the in-plane rows of both loops."""
        import mujoco

        m = self.model
        d = self.data if data is None else data
        rows = []
        for i in (1, 2):
            jac = []
            for name in (f"rod{i}_end", f"platform_c{i}"):
                jp = np.zeros((3, m.nv))
                mujoco.mj_jacSite(m, d, jp, None, self._site[name])
                jac.append(jp[:2])
            rows.append(jac[0] - jac[1])
        return np.vstack(rows)

    def motion_basis(self, data=None) -> np.ndarray:
        """N (nv, 2): the velocities the loops allow per unit rate of θ1, θ2.

        Columns of the actuated DOFs are the identity; the others solve J_u δu = −J_a δθ.
        """
        Jc = self.loop_jacobian(data)
        N = np.zeros((self.model.nv, 2))
        N[self.actuated] = np.eye(2)
        N[self.others] = -np.linalg.solve(Jc[:, self.others], Jc[:, self.actuated])
        return N

    @cached_property
    def _inverse_data(self):
        import mujoco

        return mujoco.MjData(self.model)

    def inverse_dynamics(self, states: PlanStates) -> np.ndarray:
        """Actuated torques (n, 2) [N m] of the planned motion, by MuJoCo.

        MuJoCo's ``mj_inverse`` with the loops active answers with its *soft* constraint
        forces. Instead: the unconstrained inverse dynamics of all six joints (constraints
        disabled: the generalized forces f the tree needs for this motion), projected onto
        the two motors by virtual work over the motions the loops allow, τ = Nᵀ f (the loop
        forces do no work along N, so they drop out).
        """
        import mujoco

        m = self.model
        d = self._inverse_data
        saved = m.opt.disableflags
        m.opt.disableflags = saved | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        try:
            tau = np.empty((len(states.qpos), 2))
            for k in range(len(states.qpos)):
                d.qpos[self.qpos_index] = states.qpos[k]
                d.qvel[self.dof_index] = states.qvel[k]
                d.qacc[self.dof_index] = states.qacc[k]
                mujoco.mj_inverse(m, d)
                tau[k] = self.motion_basis(d).T @ d.qfrc_inverse
        finally:
            m.opt.disableflags = saved
        return tau

    def joint_inertia(self, qpos) -> np.ndarray:
        """Joint-space inertia Nᵀ M N (2, 2) [kg m^2] of the closed chain at qpos (JOINTS)."""
        import mujoco

        m = self.model
        d = self._inverse_data
        d.qpos[self.qpos_index] = qpos
        mujoco.mj_forward(m, d)
        N = self.motion_basis(d)
        MN = np.empty_like(N)
        for j in range(2):  # M·N column by column (mj_mulM: same call in MuJoCo 3 and 4)
            res = np.zeros(m.nv)
            mujoco.mj_mulM(m, d, res, np.ascontiguousarray(N[:, j]))
            MN[:, j] = res
        return N.T @ MN
