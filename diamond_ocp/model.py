"""The Diamond robot, symbolic in CasADi (SPEC §1–2, paper eqs. 1–4).

Kinematics. With the parallelograms the platform translates, so position kinematics are
those of a five-bar with half-span e = e_base − e_platform: for chain i (σ₁ = +1, σ₂ = −1)
let d_i = r − (σ_i e, 0). The elbow B_i satisfies |d_i − l1 u(θ_i)| = l2, u(θ) = (cos θ, sin θ),
so d_i·u(θ_i) = k_i = (|d_i|² + l1² − l2²)/(2 l1) and

    θ_i = ψ_i − π/2 + σ_i α_i,   ψ_i = atan2(d_ix, −d_iy),   α_i = acos(k_i/|d_i|)

ψ_i is the angle of d_i from straight down; it has no branch cut anywhere below the base
(y < 0), so θ_i is continuous there: θ₁ ∈ (−π, π), θ₂ ∈ (−2π, 0). In particular the left arm
passes θ = −π (pointing left) without a jump of 2π. The sign σ_i α_i is the "elbows out"
working mode: z of (C_i − A_i) × (B_i − A_i) has the sign of σ_i.

Dynamics (lumped masses, SPEC §2), by virtual work. The arms rotate about fixed axes with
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
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .config import Robot

SIGMA = (1.0, -1.0)  # chain 1 is the right chain


@dataclass(frozen=True)
class MassModel:
    """The lumped quantities the dynamics use (SI units)."""

    I_a: float       # kg m^2, arm inertia about its axis incl. the elbow's half distal mass
    gravity_moment: float  # kg m, m_arm l_c + m_dist/2 l1 (times g cos θ gives N m)
    M: float         # kg, mass moving with the platform

    @classmethod
    def of(cls, robot: Robot) -> "MassModel":
        return cls(
            I_a=robot.I_arm + 0.5 * robot.m_dist * robot.l1**2,
            gravity_moment=robot.m_arm * robot.l_c + 0.5 * robot.m_dist * robot.l1,
            M=robot.m_platform + robot.m_payload + robot.m_dist,
        )


def _ik_expr(robot: Robot, r):
    """Joint angles q (2,) of platform position r (2,) as CasADi expressions."""
    qs = []
    for sigma in SIGMA:
        dx = r[0] - sigma * robot.e
        dy = r[1]
        dist2 = dx * dx + dy * dy
        k = (dist2 + robot.l1**2 - robot.l2**2) / (2 * robot.l1)
        alpha = ca.acos(k / ca.sqrt(dist2))
        psi = ca.atan2(dx, -dy)
        qs.append(psi - np.pi / 2 + sigma * alpha)
    return ca.vertcat(*qs)


def _conditioning_expr(robot: Robot, r):
    """Distances from the singularities (0 = singular).

    Rows 0–1: sin²α_i of chain 1 and 2, the squared sine of the angle between the arm and the
    line from its joint to the platform joint; negative when out of reach, 0 when arm and
    distal rod are aligned (serial singularity: θ̇ unbounded for a finite platform velocity).
    Row 2: the sine of the angle between the two distal rods (parallel singularity: J⁻¹
    unbounded, the platform moves with the motors locked).
    """
    rods = []
    out = []
    for sigma in SIGMA:
        dx = r[0] - sigma * robot.e
        dy = r[1]
        dist2 = dx * dx + dy * dy
        k = (dist2 + robot.l1**2 - robot.l2**2) / (2 * robot.l1)
        out.append(1 - k * k / dist2)  # sin² α, negative when out of reach
    q = _ik_expr(robot, r)
    for i, sigma in enumerate(SIGMA):
        elbow = ca.vertcat(sigma * robot.e + robot.l1 * ca.cos(q[i]), robot.l1 * ca.sin(q[i]))
        rods.append((r - elbow) / robot.l2)
    sin_rods = rods[0][0] * rods[1][1] - rods[0][1] * rods[1][0]
    return ca.vertcat(out[0], out[1], sin_rods)


class DiamondModel:
    """CasADi functions of one robot: kinematics, hybrid dynamics and path coefficients."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.mass = MassModel.of(robot)
        m = self.mass
        r = ca.SX.sym("r", 2)
        v = ca.SX.sym("v", 2)
        a = ca.SX.sym("a", 2)
        q = _ik_expr(robot, r)
        J = ca.jacobian(q, r)
        Jv = ca.mtimes(J, v)
        # (∂(J v)/∂r)·w = Σ_k (∂J/∂r_k) w_k v = J̇(r, w)·v; with w = v it is J̇ v.
        Jdot_v = ca.mtimes(ca.jacobian(Jv, r), v)
        JinvT = ca.inv(J.T)
        G = m.gravity_moment * robot.g * ca.cos(q)
        D = m.I_a * J + m.M * JinvT
        Hv = m.I_a * Jdot_v
        grav = G + m.M * robot.g * ca.mtimes(JinvT, ca.DM([0.0, 1.0]))
        tau = ca.mtimes(D, a) + Hv + grav

        self.ik = ca.Function("ik", [r], [q], ["r"], ["q"])
        self.conditioning = ca.Function(
            "conditioning", [r], [_conditioning_expr(robot, r)], ["r"], ["measures"])
        self.jacobian = ca.Function("jacobian", [r], [J], ["r"], ["J"])
        self.inverse_dynamics = ca.Function(
            "inverse_dynamics", [r, v, a], [tau], ["r", "v", "a"], ["tau"])
        self.hybrid_terms = ca.Function(
            "hybrid_terms", [r, v], [D, Hv, grav], ["r", "v"], ["D", "Hv", "g"])
        self.joint_rates = ca.Function(
            "joint_rates", [r, v, a], [ca.mtimes(J, v), ca.mtimes(J, a) + Jdot_v],
            ["r", "v", "a"], ["qd", "qdd"])

        # Path coefficients (eq. 4): with v = f' ṡ, a = f' s̈ + f'' ṡ².
        f_s = ca.SX.sym("f_s", 2)
        f_ss = ca.SX.sym("f_ss", 2)
        D_r, _, g_r = (ca.substitute(x, v, f_s) for x in (D, Hv, grav))
        Jdot_fs_fs = ca.substitute(Jdot_v, v, f_s)
        q_s = ca.mtimes(J, f_s)
        q_ss = ca.mtimes(J, f_ss) + Jdot_fs_fs
        a2 = ca.mtimes(D_r, f_s)
        a1 = ca.mtimes(D_r, f_ss) + m.I_a * Jdot_fs_fs
        a0 = g_r
        self.path_terms = ca.Function(
            "path_terms", [r, f_s, f_ss], [q, q_s, q_ss, a2, a1, a0, ca.det(J)],
            ["r", "f_s", "f_ss"], ["q", "q_s", "q_ss", "a2", "a1", "a0", "detJ"])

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
