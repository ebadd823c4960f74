"""The Diamond robot, symbolic in CasADi (docs/reference.md, "Model"; paper eqs. 1–4).

Kinematics. With the parallelograms the platform translates, so position kinematics are
those of a five-bar with half-span e = e_base − e_platform: for chain i (σ₁ = +1, σ₂ = −1)
let d_i = r − (σ_i e, 0). The elbow B_i satisfies |d_i − l1 u(θ_i)| = l2, u(θ) = (cos θ, sin θ),
so d_i·u(θ_i) = k_i = (|d_i|² + l1² − l2²)/(2 l1) and

    θ_i = ψ_i − π/2 + σ_i α_i,   ψ_i = atan2(d_ix, −d_iy),   α_i = acos(k_i/|d_i|)

ψ_i is the angle of d_i from straight down; it has no branch cut anywhere below the base
(y < 0), so θ_i is continuous there: θ₁ ∈ (−π, π), θ₂ ∈ (−2π, 0). In particular the left arm
passes θ = −π (pointing left) without a jump of 2π. The sign σ_i α_i is the "elbows out"
working mode: z of (C_i − A_i) × (B_i − A_i) has the sign of σ_i.

Dynamics (lumped masses), by virtual work. The arms rotate about fixed axes with
inertia I_a = I_arm + m_dist/2·l1² (the half distal mass at the elbow) and gravity moment
G_i = (m_arm l_c + m_dist/2·l1)·g·cos θ_i; the platform carries the point mass
M = m_platform + m_payload + m_dist (the half distal masses of both chains). Virtual work
τ·δq = Σ_i (I_a θ̈_i + G_i) δθ_i + M (a + g ŷ)·δr with δq = J δr gives

    τ = D(r) a + H(r, v) v + g(r)                                   (paper eq. 1)
    D = I_a J + M J⁻ᵀ,   H(r, v) = I_a J̇(r, v),   g(r) = G(q(r)) + M g J⁻ᵀ ŷ

with J = ∂q/∂r and q̈ = J a + J̇ v (eq. 2). Note that m_arm enters only through gravity: the
arm's own inertia is part of I_arm. Along r = f(s) (eq. 3–4):

    τ = a₂ s̈ + a₁ ṡ² + a₀,   a₂ = D f',  a₁ = D f'' + H(r, f') f',  a₀ = g(r)
    q' = J f',   q'' = J f'' + J̇(r, f') f'

Every function here is built once per process with the robot's parameters as an input
(``ROBOT_PARAMETERS``), so one function — and one compiled library of it — serves every
robot; ``DiamondModel`` binds them to one robot for the numeric conveniences.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from .config import Robot

SIGMA = (1.0, -1.0)  # chain 1 is the right chain
ROBOT_PARAMETERS = ("l1", "l2", "e_base", "e_platform", "I_arm", "m_arm", "l_c", "m_dist",
                    "m_platform", "m_payload", "g")


def robot_vector(robot: Robot) -> np.ndarray:
    """The robot's parameters in the order of ROBOT_PARAMETERS, (11,) SI units."""
    return np.array([float(getattr(robot, k)) for k in ROBOT_PARAMETERS])


@dataclass(frozen=True)
class MassModel:
    """The lumped quantities the dynamics use (SI units); fields numbers or CasADi SX."""

    I_a: object            # kg m^2, arm inertia about its axis incl. the elbow's half distal mass
    gravity_moment: object  # kg m, m_arm l_c + m_dist/2 l1 (times g cos θ gives N m)
    M: object              # kg, mass moving with the platform

    @classmethod
    def of(cls, robot) -> "MassModel":
        return cls(
            I_a=robot.I_arm + 0.5 * robot.m_dist * robot.l1**2,
            gravity_moment=robot.m_arm * robot.l_c + 0.5 * robot.m_dist * robot.l1,
            M=robot.m_platform + robot.m_payload + robot.m_dist,
        )


class _Symbols:
    """The robot parameters as CasADi symbols with the Robot field names."""

    def __init__(self):
        self.vector = ca.SX.sym("robot", len(ROBOT_PARAMETERS))
        for i, k in enumerate(ROBOT_PARAMETERS):
            setattr(self, k, self.vector[i])
        self.e = self.e_base - self.e_platform


def _recip(x):
    """1/x as a node of its own that products share: CasADi rewrites y·(1/x) as y/x (a
    division per product); 2/(2x) is the same number (doubling is exact) and stays one
    division, each use a multiplication."""
    return 2 / (2 * x)


def _ik_expr(rb, r):
    """Joint angles q (2,) of platform position r (2,) as CasADi expressions."""
    qs = []
    for sigma in SIGMA:
        dx = r[0] - sigma * rb.e
        dy = r[1]
        dist2 = dx * dx + dy * dy
        k = (dist2 + rb.l1**2 - rb.l2**2) / (2 * rb.l1)
        alpha = ca.acos(k / ca.sqrt(dist2))
        psi = ca.atan2(dx, -dy)
        qs.append(psi - np.pi / 2 + sigma * alpha)
    return ca.vertcat(*qs)


def _conditioning_expr(rb, r):
    """Distances from the singularities (0 = singular).

    Rows 0–1: sin²α_i of chain 1 and 2, the squared sine of the angle between the arm and the
    line from its joint to the platform joint; negative when out of reach, 0 when arm and
    distal rod are aligned (serial singularity: θ̇ unbounded for a finite platform velocity).
    Row 2: the sine of the angle between the two distal rods (parallel singularity: J⁻¹
    unbounded, the platform moves with the motors locked).
    """
    rods = []
    out = []
    inv_l2 = _recip(rb.l2)   # reciprocals once (the workspace check: ~2000 points per path)
    for sigma in SIGMA:
        dx = r[0] - sigma * rb.e
        dy = r[1]
        dist2 = dx * dx + dy * dy
        k = (dist2 + rb.l1**2 - rb.l2**2) * _recip(2 * rb.l1)
        out.append(1 - k * k * _recip(dist2))  # sin² α, negative when out of reach
    for sigma in SIGMA:
        rods.append((r - _elbow(rb, r, sigma)) * inv_l2)
    sin_rods = rods[0][0] * rods[1][1] - rods[0][1] * rods[1][0]
    return ca.vertcat(out[0], out[1], sin_rods)


def _arm_direction(rb, r, sigma):
    """u(θ) = (cos θ, sin θ) of chain σ's arm at platform position r, without the angles:
    with d = r − (σ e, 0), ρ = |d|, θ = ψ − π/2 + σ α (_ik_expr), u(θ) = (sin(ψ + σα),
    −cos(ψ + σα)) where sin ψ = d_x/ρ, cos ψ = −d_y/ρ, cos α = k/ρ, sin α = √(1 − cos²α)
    (α in [0, π], acos's range); 1/ρ and 1/(2 l1) once each (a division costs several
    multiplications: _recip). tests/test_model.py holds it to the angles' form."""
    dx = r[0] - sigma * rb.e
    dy = r[1]
    dist2 = dx * dx + dy * dy
    inv_rho = _recip(ca.sqrt(dist2))
    k = (dist2 + rb.l1**2 - rb.l2**2) * _recip(2 * rb.l1)
    s_psi, c_psi = dx * inv_rho, -dy * inv_rho
    c_al = k * inv_rho
    s_al = ca.sqrt(1 - c_al * c_al)
    return ca.vertcat(s_psi * c_al + sigma * c_psi * s_al, -(c_psi * c_al - sigma * s_psi * s_al))


def _elbow(rb, r, sigma):
    """The elbow B = (σ e, 0) + l1 u(θ) of chain σ at platform position r, without the
    angles (_arm_direction). The workspace check evaluates it at ~2000 points per path (no
    atan2, acos, cos, sin: ~4x cheaper)."""
    return ca.vertcat(sigma * rb.e, 0) + rb.l1 * _arm_direction(rb, r, sigma)


def _kinematics(rb, r, v):
    """J = ∂θ/∂r, J̇v (the part of θ̈ that r̈ does not give), J⁻ᵀ and cos θ (2,) at platform
    position r and velocity v, from the loop closure instead of derivatives of the angles:
    with u_i the arm's direction (_arm_direction), u⊥_i = (−sin θ_i, cos θ_i) and the distal
    rod w_i = r − B_i (|w_i| = l2), d/dt |w_i|² = 0 gives

        θ̇_i = w_i·ṙ / δ_i,   δ_i = l1 w_i·u⊥_i,   so J's row i is w_iᵀ / δ_i;
        θ̈_i = (w_i·r̈ + l1 θ̇_i² w_i·u_i + |ẇ_i|²) / δ_i,   ẇ_i = ṙ − l1 u⊥_i θ̇_i;

    and J = diag(1/δ) W (W's rows the w_i), so J⁻ᵀ = diag(δ) W⁻ᵀ with W⁻¹ = adj W / det W.
    The same numbers as the inverse kinematics differentiated (tests/test_model.py, to
    ~1e-15), in 6 divisions (_recip) instead of 53 and no atan2, acos, cos: along a path the
    model (path_terms) at 1801 points 204 -> 137 µs, its s-derivatives (path_terms_3) 464 ->
    235 µs, compiled (288 and 578 µs with the angles, their derivatives and cos θ in them)."""
    W, delta, inv_delta, jd, cos_q = [], [], [], [], []
    for sigma in SIGMA:
        u = _arm_direction(rb, r, sigma)
        ux, uy = u[0], u[1]
        wx, wy = r[0] - (sigma * rb.e + rb.l1 * ux), r[1] - rb.l1 * uy
        d = rb.l1 * (wy * ux - wx * uy)                # l1 w·u⊥
        inv_d = _recip(d)
        th_d = (wx * v[0] + wy * v[1]) * inv_d          # θ̇_i
        ewx, ewy = v[0] + rb.l1 * uy * th_d, v[1] - rb.l1 * ux * th_d   # ẇ_i
        jd.append((rb.l1 * th_d * th_d * (wx * ux + wy * uy) + ewx * ewx + ewy * ewy) * inv_d)
        W.append((wx, wy))
        delta.append(d)
        inv_delta.append(inv_d)
        cos_q.append(ux)
    (w1x, w1y), (w2x, w2y) = W
    J = ca.vertcat(ca.horzcat(w1x * inv_delta[0], w1y * inv_delta[0]),
                   ca.horzcat(w2x * inv_delta[1], w2y * inv_delta[1]))
    inv_det = _recip(w1x * w2y - w1y * w2x)
    JinvT = ca.vertcat(ca.horzcat(delta[0] * w2y * inv_det, -delta[0] * w2x * inv_det),
                       ca.horzcat(-delta[1] * w1y * inv_det, delta[1] * w1x * inv_det))
    return J, ca.vertcat(*jd), JinvT, ca.vertcat(*cos_q)


@dataclass(frozen=True)
class GenericModel:
    """CasADi Functions of (…, robot): the robot's 11 parameters are the last input."""

    ik: ca.Function                # (r, robot) -> q
    jacobian: ca.Function          # (r, robot) -> J = dq/dr
    inverse_dynamics: ca.Function  # (r, v, a, robot) -> tau (eq. 1)
    conditioning: ca.Function      # (r, robot) -> singularity measures (3)
    path_terms: ca.Function        # (F, robot) -> q_s, q_ss, a2, a1, a0 (eq. 4), each 2
    path_terms_3: ca.Function      # (F, robot) -> q_sss, a2_s, a1_s, a0_s, each 2
    path_angles: ca.Function       # (F, robot) -> q (2): the joint angles along the path


@lru_cache(maxsize=1)
def generic_model() -> GenericModel:
    """The model's functions, built once per process for every robot.

    F = (f, f_s, f_ss, f_sss) (8,): the path point and its first three s-derivatives
    [m, -, 1/m, 1/m^2]; the third-order terms are exact s-derivatives by forward-mode AD
    along the path (d/ds = Σ_k ∂/∂f^(k) · f^(k+1)).

    The functions evaluated along every new path (conditioning, path_terms, path_terms_3,
    path_angles, compiled by evaluate.py) are built with common subexpressions merged
    (CasADi's "cse"): the substitutions of r = f(s) into q, J, D and g, and the derivatives,
    repeat the inverse kinematics and its derivatives otherwise. The merge is structural
    (the same operations on the same operands, evaluated once), so the values are the same
    bits (tests/test_model.py); path_terms 568 -> 214 instructions (28 -> 6 divisions),
    path_terms_3 1822 -> 472 (113 -> 15). J, J̇v, J⁻ᵀ and the gravity torque's cos θ come from the loop
    closure without the angles (_kinematics), so that path_terms and path_terms_3 need no
    atan2, acos or cos: the angles are path_angles, evaluated where they are asked for
    (Coefficients.q). Compiled, at 1801 path points (min of 300 calls): path_terms 137 us
    (288 with the angles, their derivatives and cos θ in it), path_terms_3 235 us (578),
    path_angles 110 us; the workspace check's conditioning 50 us.
    """
    return _generic_model(cse=True)


def _generic_model(cse: bool) -> GenericModel:
    """generic_model's functions; cse: merge common subexpressions in the functions
    evaluated along the path (False: as the expressions were written, for the tests)."""
    opts = {"cse": cse}
    rb = _Symbols()
    m = MassModel.of(rb)
    r, v, a = ca.SX.sym("r", 2), ca.SX.sym("v", 2), ca.SX.sym("a", 2)
    q = _ik_expr(rb, r)
    J, Jdot_v, JinvT, cos_q = _kinematics(rb, r, v)   # without the angles (its docstring)
    G = m.gravity_moment * rb.g * cos_q
    D = m.I_a * J + m.M * JinvT
    grav = G + m.M * rb.g * ca.mtimes(JinvT, ca.DM([0.0, 1.0]))
    tau = ca.mtimes(D, a) + m.I_a * Jdot_v + grav
    th = rb.vector

    # Path coefficients (eq. 4): with v = f' ṡ, a = f' s̈ + f'' ṡ².
    F = ca.SX.sym("F", 8)
    f, f_s, f_ss, f_sss = F[0:2], F[2:4], F[4:6], F[6:8]
    F_s = ca.vertcat(f_s, f_ss, f_sss, ca.SX.zeros(2))  # d/ds of F (f_ssss never needed)
    at_f = [r, v]
    D_f, grav_f = (ca.substitute(x, ca.vertcat(*at_f), ca.vertcat(f, f_s)) for x in (D, grav))
    Jdot_fs_fs = ca.substitute(Jdot_v, ca.vertcat(r, v), ca.vertcat(f, f_s))
    J_f = ca.substitute(J, r, f)
    q_f = ca.substitute(q, r, f)
    q_s = ca.mtimes(J_f, f_s)
    q_ss = ca.mtimes(J_f, f_ss) + Jdot_fs_fs
    a2 = ca.mtimes(D_f, f_s)
    a1 = ca.mtimes(D_f, f_ss) + m.I_a * Jdot_fs_fs
    a0 = grav_f

    def d_ds(x):
        return ca.jtimes(x, F, F_s)

    return GenericModel(
        ik=ca.Function("ik", [r, th], [q], ["r", "robot"], ["q"]),
        jacobian=ca.Function("jacobian", [r, th], [J], ["r", "robot"], ["J"]),
        inverse_dynamics=ca.Function("inverse_dynamics", [r, v, a, th], [tau],
                                     ["r", "v", "a", "robot"], ["tau"]),
        conditioning=ca.Function("conditioning", [r, th], [_conditioning_expr(rb, r)],
                                 ["r", "robot"], ["measures"], opts),
        path_terms=ca.Function("path_terms", [F, th], [q_s, q_ss, a2, a1, a0],
                               ["F", "robot"], ["q_s", "q_ss", "a2", "a1", "a0"], opts),
        path_terms_3=ca.Function("path_terms_3", [F, th],
                                 [d_ds(q_ss), d_ds(a2), d_ds(a1), d_ds(a0)],
                                 ["F", "robot"], ["q_sss", "a2_s", "a1_s", "a0_s"], opts),
        path_angles=ca.Function("path_angles", [F, th], [q_f], ["F", "robot"], ["q"], opts),
    )


class DiamondModel:
    """The model's functions bound to one robot (CasADi Functions of r, v, a only)."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.mass = MassModel.of(robot)
        g = generic_model()
        th = ca.DM(robot_vector(robot))
        r, v, a = ca.SX.sym("r", 2), ca.SX.sym("v", 2), ca.SX.sym("a", 2)
        self.ik = ca.Function("ik", [r], [g.ik(r, th)], ["r"], ["q"])
        self.jacobian = ca.Function("jacobian", [r], [g.jacobian(r, th)], ["r"], ["J"])
        self.conditioning = ca.Function("conditioning", [r], [g.conditioning(r, th)],
                                        ["r"], ["measures"])
        self.inverse_dynamics = ca.Function(
            "inverse_dynamics", [r, v, a], [g.inverse_dynamics(r, v, a, th)],
            ["r", "v", "a"], ["tau"])

    # --- numpy conveniences ----------------------------------------------------------------

    def fk(self, q) -> np.ndarray:
        """Forward kinematics (numpy): platform position r (2,) for joint angles q (2,).

        The platform is the lower intersection of the circles of radius l2 about the elbows
        of the equivalent five-bar (the working mode with the platform below the elbows).
        """
        rb = self.robot
        q = np.asarray(q, dtype=float)
        b1 = np.array([rb.e + rb.l1 * np.cos(q[0]), rb.l1 * np.sin(q[0])])
        b2 = np.array([-rb.e + rb.l1 * np.cos(q[1]), rb.l1 * np.sin(q[1])])
        w = b1 - b2
        half = 0.5 * np.linalg.norm(w)
        h = np.sqrt(rb.l2**2 - half**2)
        n = np.array([w[1], -w[0]]) / (2 * half)  # w rotated by -90°: points down for w ≈ +x
        return 0.5 * (b1 + b2) + h * n

    def energy(self, r, v) -> float:
        """Kinetic plus potential energy [J] of the lumped model at position r, velocity v.

        Written from the point masses directly (arm rotation, elbow, platform), independent
        of D, H, g: used to check τ·q̇ = dE/dt.
        """
        rb, m = self.robot, self.mass
        r = np.asarray(r, dtype=float)
        v = np.asarray(v, dtype=float)
        q = np.asarray(self.ik(r)).ravel()
        qd = np.asarray(self.jacobian(r)) @ v
        kinetic = 0.5 * rb.I_arm * qd @ qd + 0.5 * m.M * v @ v
        kinetic += 0.5 * (0.5 * rb.m_dist) * (rb.l1**2) * qd @ qd  # elbow masses
        potential = rb.g * (rb.m_arm * rb.l_c + 0.5 * rb.m_dist * rb.l1) * np.sin(q).sum()
        potential += rb.g * m.M * r[1]
        return float(kinetic + potential)
