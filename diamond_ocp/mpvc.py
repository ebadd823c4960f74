"""Maximum path velocity curve, paper Section 3 (eqs. 5–12).

For each joint the torque limit |a2_i s̈ + a1_i ṡ² + a0_i| ≤ τ_max bounds s̈ to an interval
(eq. 6–7). At a given ṡ² = b a path acceleration exists iff the two intervals overlap, which
the paper writes as the pair of inequalities A b + B + C ≥ 0, −A b − B + C ≥ 0 (eq. 8–9) with
A = a1_1/a2_1 − a1_2/a2_2, B = a0_1/a2_1 − a0_2/a2_2, C = τ_max(|1/a2_1| + |1/a2_2|).

Multiplying by |a2_1 a2_2| removes the divisions and covers the a2_i = 0 cases of eq. (7)
in the same formula. With each joint's row sign-normalised so that a2_i ≥ 0
(a row with a2_i < 0 is multiplied by −1, which leaves |τ_i| ≤ τ_max unchanged):

    |K b + E| ≤ S,   K = a1_1 a2_2 − a1_2 a2_1,  E = a0_1 a2_2 − a0_2 a2_1,
                     S = τ_max (a2_1 + a2_2)

If a2_1 = 0 this is exactly |a1_1 b + a0_1| ≤ τ_max scaled by a2_2 (joint 1 cannot be
influenced by s̈, so it bounds ṡ directly); if both vanish, each joint bounds b on its own.
The largest admissible b gives ṡ_max^τ (eq. 10); the joint-velocity limit gives
ṡ_max^v = q̇_max min_i 1/|q'_i| (eq. 11–12); the MPVC is their minimum (eq. 12).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .coefficients import Coefficients

A2_ZERO = 1e-12  # N m s^2/m: |a2_i| below this counts as a zero-inertia point (eq. 7)


@dataclass(frozen=True)
class MPVC:
    """ṡ_max^τ, ṡ_max^v and their minimum [m/s] at the path parameters s [m], all (n,).

    ``static_ok`` is False where no s̈ can hold the torque limits even at ṡ = 0 (the motors
    cannot carry the robot against gravity there).
    """

    s: np.ndarray
    sd_tau: np.ndarray
    sd_vel: np.ndarray
    static_ok: np.ndarray

    @property
    def sd_max(self) -> np.ndarray:
        return np.minimum(self.sd_tau, self.sd_vel)


def _normalised(c: Coefficients):
    sign = np.where(c.a2 < 0, -1.0, 1.0)
    return c.a2 * sign, c.a1 * sign, c.a0 * sign


def torque_b_max(c: Coefficients, tau_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Largest b = ṡ² [m²/s²] admissible for the torque limits, and static feasibility."""
    a2, a1, a0 = _normalised(c)
    K = a1[:, 0] * a2[:, 1] - a1[:, 1] * a2[:, 0]
    E = a0[:, 0] * a2[:, 1] - a0[:, 1] * a2[:, 0]
    S = tau_max * (a2[:, 0] + a2[:, 1])
    b_max = np.full(len(c.s), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        b_max = np.where(K > 0, (S - E) / K, b_max)
        b_max = np.where(K < 0, (S + E) / -K, b_max)
    static_ok = np.abs(E) <= S
    # Both joints with a2 = 0: each bounds b directly.
    both = (a2[:, 0] <= A2_ZERO) & (a2[:, 1] <= A2_ZERO)
    if np.any(both):
        for i in range(2):
            k1, k0 = a1[both, i], a0[both, i]
            with np.errstate(divide="ignore", invalid="ignore"):
                lim = np.where(k1 > 0, (tau_max - k0) / k1,
                               np.where(k1 < 0, (tau_max + k0) / -k1, np.inf))
            b_max[both] = np.minimum(b_max[both], lim)
            static_ok[both] &= np.abs(k0) <= tau_max
    return np.maximum(b_max, 0.0), static_ok


def velocity_b_max(c: Coefficients, qd_max: float | None) -> np.ndarray:
    """Largest b admissible for |q'_i| ṡ ≤ q̇_max (eq. 11), [m²/s²]."""
    if qd_max is None:
        return np.full(len(c.s), np.inf)
    qs2 = np.max(c.q_s**2, axis=1)
    with np.errstate(divide="ignore"):
        return np.where(qs2 > 0, qd_max**2 / qs2, np.inf)


def mpvc(c: Coefficients, tau_max: float, qd_max: float | None) -> MPVC:
    b_tau, ok = torque_b_max(c, tau_max)
    return MPVC(s=c.s, sd_tau=np.sqrt(b_tau), sd_vel=np.sqrt(velocity_b_max(c, qd_max)),
                static_ok=ok)


def check_static(dyn) -> None:
    """Raise InfeasibleError where the motors cannot hold the robot at rest on the path."""
    from .errors import InfeasibleError

    c = dyn.fine
    _, ok = torque_b_max(c, dyn.problem.limits.tau_max)
    if not np.all(ok):
        k = int(np.argmin(ok))
        tau_static = np.max(np.abs(c.a0[k]))
        raise InfeasibleError(
            f"limits.tau_max = {dyn.problem.limits.tau_max:g} N m cannot hold the robot at "
            f"s = {c.s[k]:.4f} m, r = ({c.f[k, 0]:.4f}, {c.f[k, 1]:.4f}) m: no path "
            f"acceleration keeps both torques within the limit there (gravity alone needs "
            f"{tau_static:.3g} N m)", s=float(c.s[k]))
