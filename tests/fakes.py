"""A path with constant coefficients: a double integrator with closed-form optima."""

import numpy as np

from diamond_ocp.coefficients import Coefficients
from diamond_ocp.path import Path, Segment


class ConstantDynamics:
    """tau_i = m s'' (a2 = m, a1 = a0 = 0), q'_i = k on a straight path of length L.

    The optimum from rest to rest under |s''| <= tau_max/m and |s'| <= qd_max/k is
    bang-bang (or bang-cruise-bang): T = 2 sqrt(L/a) or L/v + v/a.
    """

    def __init__(self, problem, L=0.3, m=0.5, k=2.0):
        self.problem = problem
        self.m, self.k, self.L = m, k, L
        seg = Segment("line", 0.0, L, np.array([[0.0, -0.7], [1.0, 0.0]]))
        self.path = Path(segments=(seg,), direction=1.0)
        self.fine = self.at(np.linspace(0, L, 2001))

    @property
    def length(self):
        return self.L

    def at(self, s, side="right", third=False):
        s = np.atleast_1d(np.asarray(s, dtype=float))
        n = len(s)
        ones, zeros = np.ones((n, 2)), np.zeros((n, 2))
        f = np.column_stack([s, np.full(n, -0.7)])
        return Coefficients(s=s, f=f, f_s=np.tile([1.0, 0.0], (n, 1)), f_ss=zeros,
                            f_sss=zeros, f_ssss=zeros, q=zeros, q_s=self.k * ones,
                            q_ss=zeros, q_sss=zeros, a2=self.m * ones, a1=zeros, a0=zeros,
                            a2_s=zeros, a1_s=zeros, a0_s=zeros)

    def closed_form_time(self):
        lim = self.problem.limits
        a = lim.tau_max / self.m
        v = lim.qd_max / self.k if lim.qd_max is not None else np.inf
        if self.L > v * v / a:
            return self.L / v + v / a
        return 2 * np.sqrt(self.L / a)
