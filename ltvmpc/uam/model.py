"""The paper's system: a wheeled unmanned aerial manipulator (UAM) balancing on top of a pipe.

State ``x = [theta, theta_dot]`` (rad, rad/s): tilt of the line pipe-centre -> UAM centroid from vertical.
Input ``u = [F_T, tau_2, tau_3]`` (N, N m, N m): lateral propeller thrust and the two wheel torques.
Disturbance ``d = [F_D]`` (N): wind drag force at the centroid, acting ``theta_1`` above horizontal.

Dynamics (spec ``uam-pipe-model.md``, paper eq. 12 with the gravity sign corrected)::

    m L theta_ddot = F_t = m g sin(theta) + F_T + (tau_2 + tau_3) cos(theta_s) / R_w + F_D cos(theta_1 + theta)

Contact quantities (paper eqs. 19-24)::

    F_n0 = m g cos(theta) + F_D sin(theta_1 + theta)                  normal pressing force, total
    F_n  = F_n0 + (tau_2 - tau_3) sin(theta_s) / R_w                  resultant on the body normal axis
    b    = mu R_w F_n0 / (2 cos(theta_s))                              no-slip torque bound per wheel

Model notes (deliberate decisions, see the README section "Model notes"):

* gravity enters with ``+`` (inverted pendulum; the paper's printed ``-`` contradicts its own linearisation);
* ``B_c = [[0, 0, 0], [1/(mL), cos(theta_s)/(mL R_w), cos(theta_s)/(mL R_w)]] = [[0,0,0],[0.2, 8.66, 8.66]]``
  from Table 1 (the paper's printed B uses mL = 2.5 and is not reproduced);
* the prediction model is explicit Euler; the simulated plant is integrated with RK4 sub-steps;
* ``C_d`` already includes the windward area.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..exceptions import ConfigurationError
from ..models.base import Model


#: How the total normal force ``F_n0`` is modelled. ``"paper"``: ``m g cos(theta) + F_D sin(theta_1 + theta)``
#: (eq. 22 as printed). ``"physical"``: ``m g cos(theta) - F_D sin(theta_1 + theta) - m L theta_dot^2``; with
#: the corrected gravity sign a wind at ``theta_1`` above horizontal lifts the tilted vehicle off the pipe
#: (the wind term's sign), and moving on the circle of radius ``L`` round the pipe's centre takes the
#: centripetal force ``m L theta_dot^2`` from the normal force.
NORMAL_FORCE_MODELS = ("paper", "physical")


@dataclass(frozen=True)
class UAMParams:
    """Physical parameters of the UAM on the pipe; defaults are the paper's Table 1.

    Attributes (SI units): ``m`` mass (kg); ``L`` centroid-pipe centre distance (m); ``g`` (m/s^2);
    ``R_w`` wheel radius (m); ``R_G`` pipe radius (m, geometry only); ``theta_s`` angle centroid line /
    wheel line (rad); ``gamma_s`` half-angle of the support cone (rad); ``theta_1`` wind direction above
    horizontal (rad); ``mu`` wheel/pipe friction coefficient; ``C_d`` drag coefficient times windward area
    (m^2); ``rho`` air density (kg/m^3); ``F_min, F_max`` thrust bounds (N); ``tau_min, tau_max`` wheel
    torque bounds (N m; the no-slip bound, about 0.85 N m, is far tighter); ``theta_min, theta_max`` soft
    tilt bounds (rad); ``normal_force``: ``"paper"`` (eq. 22 as printed, the default, so the paper's
    results stay reproducible) or ``"physical"`` (see :data:`NORMAL_FORCE_MODELS`).
    """

    m: float = 10.0
    L: float = 0.5
    g: float = 9.81
    R_w: float = 0.02
    R_G: float = 0.2
    theta_s: float = np.pi / 6
    gamma_s: float = np.pi / 3
    theta_1: float = np.pi / 8
    mu: float = 0.75
    C_d: float = 0.33982
    rho: float = 1.1053
    F_min: float = -10.0
    F_max: float = 10.0
    tau_min: float = -200.0
    tau_max: float = 200.0
    theta_min: float = -np.pi / 6
    theta_max: float = np.pi / 6
    normal_force: str = "paper"

    def __post_init__(self) -> None:
        if self.normal_force not in NORMAL_FORCE_MODELS:
            raise ConfigurationError(f"UAMParams.normal_force must be one of {', '.join(NORMAL_FORCE_MODELS)}, "
                                     f"got {self.normal_force!r}")
        for name in ("m", "L", "g", "R_w", "R_G", "C_d", "rho"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ConfigurationError(f"UAMParams.{name} must be finite and > 0, got {v!r}")
        if not np.isfinite(self.mu) or self.mu < 0:
            raise ConfigurationError(f"UAMParams.mu (friction coefficient) must be finite and >= 0, got {self.mu!r}")
        if not 0 < self.theta_s < np.pi / 2:
            raise ConfigurationError(f"UAMParams.theta_s must lie in (0, pi/2) rad, got {self.theta_s!r}")
        if not 0 < self.gamma_s < np.pi / 2:
            raise ConfigurationError(f"UAMParams.gamma_s must lie in (0, pi/2) rad, got {self.gamma_s!r}")
        if not np.isfinite(self.theta_1):
            raise ConfigurationError(f"UAMParams.theta_1 must be finite, got {self.theta_1!r}")
        for lo, hi in (("F_min", "F_max"), ("tau_min", "tau_max"), ("theta_min", "theta_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            if np.isnan(a) or np.isnan(b) or a >= b:
                raise ConfigurationError(f"UAMParams.{lo} < UAMParams.{hi} required, got {a!r} >= {b!r}")

    def with_mass(self, factor: float) -> "UAMParams":
        """Copy with the mass scaled by ``factor`` (e.g. 1.1 for the case-2 plant)."""
        return replace(self, m=self.m * float(factor))


class UAMPipeModel(Model):
    """Euler prediction model of the UAM on the pipe with analytic Jacobians.

    Parameters
    ----------
    params : UAMParams
        Physical parameters (default Table 1).
    ts : float
        Sample time (s), default 0.02.
    no_slip_margin : float
        Relative tightening of the hard no-slip rows used by the controller: ``|tau_i| <= (1 - margin) b``.
        Default 0.01 keeps the true plant inside its friction cone despite measurement noise and solver
        tolerance; the reported margins g3, g4 are always evaluated against the untightened bound.

    Path constraints ``g <= 0`` (ng = 7): ``normal`` (-F_n), ``cone+`` (F_t - tan(gamma_s) F_n),
    ``cone-`` (-F_t - tan(gamma_s) F_n) are soft; ``slip2+``, ``slip2-``, ``slip3+``, ``slip3-``
    (+-tau_i - (1 - margin) b) are hard.
    """

    CONSTRAINT_NAMES = ("normal", "cone+", "cone-", "slip2+", "slip2-", "slip3+", "slip3-")

    def __init__(self, params: UAMParams | None = None, ts: float = 0.02, no_slip_margin: float = 0.01):
        p = params if params is not None else UAMParams()
        if not isinstance(p, UAMParams):
            raise ConfigurationError(f"params must be a UAMParams, got {type(p).__name__}")
        if not 0.0 <= float(no_slip_margin) < 1.0:
            raise ConfigurationError(f"no_slip_margin must lie in [0, 1), got {no_slip_margin!r}")
        self.params = p
        self.no_slip_margin = float(no_slip_margin)
        super().__init__(
            nx=2, nu=3, nd=1, ts=ts,
            u_lb=[p.F_min, p.tau_min, p.tau_min], u_ub=[p.F_max, p.tau_max, p.tau_max],
            x_lb=[p.theta_min, -np.inf], x_ub=[p.theta_max, np.inf],
            state_names=["theta", "theta_dot"], input_names=["F_T", "tau_2", "tau_3"],
            constraint_names=self.CONSTRAINT_NAMES,
            soft_constraints=[True, True, True, False, False, False, False])

    # ---------------------------------------------------------------- physics (vectorised over leading axes)
    @property
    def _normal_terms(self) -> tuple[float, float]:
        """``(wind sign, centripetal factor)`` of ``F_n0`` for the parameters' ``normal_force`` model."""
        return (1.0, 0.0) if self.params.normal_force == "paper" else (-1.0, 1.0)

    def forces(self, th: Any, F_T: Any, tau_2: Any, tau_3: Any, F_D: Any, ops: Any = np,
               thd: Any = 0.0) -> tuple[Any, Any, Any]:
        """``(F_t, F_n0, F_n)`` (N) from scalars or arrays (``thd`` the tilt rate, rad/s, used by the
        ``"physical"`` normal force); ``ops`` is the math namespace (numpy or casadi).

        The single definition of the contact physics, used by the numeric model and by the NMPC's
        symbolic one.
        """
        p = self.params
        sgn, cen = self._normal_terms
        ft = (p.m * p.g * ops.sin(th) + F_T + (tau_2 + tau_3) * np.cos(p.theta_s) / p.R_w
              + F_D * ops.cos(p.theta_1 + th))
        fn0 = p.m * p.g * ops.cos(th) + sgn * F_D * ops.sin(p.theta_1 + th)
        if cen:
            fn0 = fn0 - cen * p.m * p.L * thd * thd
        fn = fn0 + (tau_2 - tau_3) * np.sin(p.theta_s) / p.R_w
        return ft, fn0, fn

    def path_rows(self, th: Any, F_T: Any, tau_2: Any, tau_3: Any, F_D: Any, ops: Any = np,
                  thd: Any = 0.0) -> list:
        """The 7 path-constraint rows ``g <= 0`` (see the class docstring) as a list, numpy or casadi."""
        p = self.params
        ft, fn0, fn = self.forces(th, F_T, tau_2, tau_3, F_D, ops, thd)
        tg = np.tan(p.gamma_s)
        k = (1.0 - self.no_slip_margin) * p.mu * p.R_w / (2.0 * np.cos(p.theta_s))
        return [-fn, ft - tg * fn, -ft - tg * fn, tau_2 - k * fn0, -tau_2 - k * fn0, tau_3 - k * fn0,
                -tau_3 - k * fn0]

    def tangential_force(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Net tangential force ``F_t = m L theta_ddot`` (N); broadcasts over leading axes."""
        return self.forces(x[..., 0], u[..., 0], u[..., 1], u[..., 2], d[..., 0])[0]

    def normal_force0(self, x: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Total normal pressing force ``F_n0`` (N) from gravity and wind (and the tilt rate, ``"physical"``)."""
        z = np.zeros_like(x[..., 0])
        return self.forces(x[..., 0], z, z, z, d[..., 0], thd=x[..., 1])[1]

    def no_slip_bound(self, x: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Per-wheel no-slip torque bound ``b = mu R_w F_n0 / (2 cos theta_s)`` (N m)."""
        p = self.params
        return p.mu * p.R_w * self.normal_force0(x, d) / (2.0 * np.cos(p.theta_s))

    def margins(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The paper's four constraint margins (Fig. 5c), shape ``(..., 4)``.

        ``g1 = F_n`` (feasible > 0), ``g2 = |F_t| - tan(gamma_s) F_n`` (<= 0),
        ``g3 = |tau_2| - b``, ``g4 = |tau_3| - b`` (<= 0), with the untightened no-slip bound b.
        """
        x, u, d = (np.asarray(a, float) for a in (x, u, d))
        p = self.params
        ft, fn0, fn = self.forces(x[..., 0], u[..., 0], u[..., 1], u[..., 2], d[..., 0], thd=x[..., 1])
        b = p.mu * p.R_w * fn0 / (2.0 * np.cos(p.theta_s))
        return np.stack([fn, np.abs(ft) - np.tan(p.gamma_s) * fn,
                         np.abs(u[..., 1]) - b, np.abs(u[..., 2]) - b], axis=-1)

    @staticmethod
    def margin_violation(margins: np.ndarray) -> np.ndarray:
        """Largest violation of the four margins, ``max(-g1, g2, g3, g4)`` over the last axis (<= 0 = satisfied)."""
        m = np.asarray(margins, float)
        return np.max(np.stack([-m[..., 0], m[..., 1], m[..., 2], m[..., 3]], axis=-1), axis=-1)

    def f_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        """Continuous dynamics for a symbolic namespace ``ops`` (e.g. casadi); ``x, u, d`` indexable."""
        ft = self.forces(x[0], u[0], u[1], u[2], d[0], ops)[0]
        return [x[1], ft / (self.params.m * self.params.L)]

    def constraints_symbolic(self, x: Any, u: Any, d: Any, ops: Any) -> list:
        """Path rows ``g <= 0`` for a symbolic namespace ``ops``."""
        return self.path_rows(x[0], u[0], u[1], u[2], d[0], ops, x[1])

    def f(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Continuous dynamics ``[theta_dot, F_t / (m L)]``; broadcasts over leading axes."""
        x, u, d = (np.asarray(a, float) for a in (x, u, d))
        p = self.params
        return np.stack([x[..., 1], self.tangential_force(x, u, d) / (p.m * p.L)], axis=-1)

    def _f_jacobians(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        n = X.shape[0]
        th = X[:, 0]
        mL = p.m * p.L
        fx = np.zeros((n, 2, 2))
        fx[:, 0, 1] = 1.0
        fx[:, 1, 0] = (p.m * p.g * np.cos(th) - D[:, 0] * np.sin(p.theta_1 + th)) / mL
        fu = np.zeros((n, 2, 3))
        fu[:, 1, :] = np.array([1.0, np.cos(p.theta_s) / p.R_w, np.cos(p.theta_s) / p.R_w]) / mL
        return fx, fu

    def linearize_batch(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        X, U, D = (np.asarray(a, float) for a in (X, U, D))
        fx, fu = self._f_jacobians(X, U, D)
        A = np.eye(2)[None] + self.ts * fx
        B = self.ts * fu
        c = X + self.ts * self.f(X, U, D) - np.einsum("nij,nj->ni", A, X) - np.einsum("nij,nj->ni", B, U)
        return A, B, c

    def _fused_constants(self) -> Any:
        """Constant matrices of :meth:`linearize_all` (computed once)."""
        if getattr(self, "_fc", None) is None:
            p = self.params
            s, c = np.sin(p.theta_s), np.cos(p.theta_s)
            tg = np.tan(p.gamma_s)
            k = (1.0 - self.no_slip_margin) * p.mu * p.R_w / (2.0 * c)
            # rows g = [ft, fn, fn0, tau2, tau3] @ M
            M = np.zeros((5, 7))
            M[0, 1], M[0, 2] = 1.0, -1.0
            M[1, 0], M[1, 1], M[1, 2] = -1.0, -tg, -tg
            M[2, 3:] = -k
            M[3, 3], M[3, 4], M[4, 5], M[4, 6] = 1.0, -1.0, 1.0, -1.0
            dft_du = np.array([1.0, c / p.R_w, c / p.R_w])
            dfn_du = np.array([0.0, s / p.R_w, -s / p.R_w])
            Gu = np.stack([dft_du, dfn_du, np.zeros(3), [0, 1.0, 0], [0, 0, 1.0]]).T @ M  # (3, 7)
            B = np.zeros((2, 3))
            B[1] = self.ts * dft_du / (p.m * p.L)
            self._fc = {"M": M, "Mx": M[:3], "Gu": np.ascontiguousarray(Gu.T), "B": B,
                        "ct1": np.cos(p.theta_1), "st1": np.sin(p.theta_1), "s": s, "c": c}
        return self._fc

    def linearize_all(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, ...]:
        """Fused :meth:`linearize_batch` + :meth:`constraint_jacobians_batch` (trig evaluated once)."""
        p, fc = self.params, self._fused_constants()
        n = X.shape[0]
        th, fd = X[:, 0], D[:, 0]
        sn, cs = np.sin(th), np.cos(th)
        s1 = fc["st1"] * cs + fc["ct1"] * sn          # sin(theta_1 + theta)
        c1 = fc["ct1"] * cs - fc["st1"] * sn          # cos(theta_1 + theta)
        mg = p.m * p.g
        sgn, cen = self._normal_terms
        thd = X[:, 1]
        grav = mg * sn + fd * c1                      # F_t without the inputs
        fn0 = mg * cs + sgn * fd * s1 - cen * p.m * p.L * thd * thd
        dft = mg * cs - fd * s1                       # d F_t / d theta
        dfn0 = sgn * fd * c1 - mg * sn                # d F_n0 / d theta
        ft = grav + U[:, 0] + (U[:, 1] + U[:, 2]) * (fc["c"] / p.R_w)
        fn = fn0 + (U[:, 1] - U[:, 2]) * (fc["s"] / p.R_w)
        g = np.column_stack([ft, fn, fn0, U[:, 1], U[:, 2]]) @ fc["M"]
        Gx = np.zeros((n, 7, 2))
        Gx[:, :, 0] = np.column_stack([dft, dfn0, dfn0]) @ fc["Mx"]
        if cen:  # d F_n0 / d theta_dot
            d1 = -2.0 * cen * p.m * p.L * thd
            Gx[:, :, 1] = np.column_stack([np.zeros(n), d1, d1]) @ fc["Mx"]
        A = np.zeros((n, 2, 2))
        A[:, 0, 0] = A[:, 1, 1] = 1.0
        A[:, 0, 1] = self.ts
        k = self.ts / (p.m * p.L)
        A[:, 1, 0] = k * dft
        c = np.zeros((n, 2))
        c[:, 1] = k * (grav - dft * th)
        B = np.broadcast_to(fc["B"], (n, 2, 3))
        Gu = np.broadcast_to(fc["Gu"], (n, 7, 3))
        return A, B, c, g, Gx, Gu

    def linearize(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A, B, c = self.linearize_batch(np.atleast_2d(x), np.atleast_2d(u), np.atleast_2d(d))
        return A[0], B[0], c[0]

    def constraints(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        g, _, _ = self.constraint_jacobians_batch(np.atleast_2d(x), np.atleast_2d(u), np.atleast_2d(d))
        return g[0]

    def constraint_jacobians(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g, Gx, Gu = self.constraint_jacobians_batch(np.atleast_2d(x), np.atleast_2d(u), np.atleast_2d(d))
        return g[0], Gx[0], Gu[0]

    def constraint_jacobians_batch(self, X: np.ndarray, U: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        X, U, D = (np.asarray(a, float) for a in (X, U, D))
        p = self.params
        n = X.shape[0]
        th = X[:, 0]
        fd = D[:, 0]
        s, c = np.sin(p.theta_s), np.cos(p.theta_s)
        tg = np.tan(p.gamma_s)
        k = (1.0 - self.no_slip_margin) * p.mu * p.R_w / (2.0 * c)
        sgn, cen = self._normal_terms
        thd = X[:, 1]
        dfn0 = -p.m * p.g * np.sin(th) + sgn * fd * np.cos(p.theta_1 + th)
        dft = p.m * p.g * np.cos(th) - fd * np.sin(p.theta_1 + th)
        dfn_du = np.array([0.0, s / p.R_w, -s / p.R_w])
        dft_du = np.array([1.0, c / p.R_w, c / p.R_w])
        g = np.stack(self.path_rows(th, U[:, 0], U[:, 1], U[:, 2], fd, thd=thd), axis=1)
        Gx = np.zeros((n, 7, 2))
        Gx[:, 0, 0] = -dfn0
        Gx[:, 1, 0] = dft - tg * dfn0
        Gx[:, 2, 0] = -dft - tg * dfn0
        Gx[:, 3:, 0] = -k * dfn0[:, None]
        if cen:  # the rows' dependence on theta_dot through F_n0
            d1 = -2.0 * cen * p.m * p.L * thd
            Gx[:, 0, 1] = -d1
            Gx[:, 1, 1] = Gx[:, 2, 1] = -tg * d1
            Gx[:, 3:, 1] = -k * d1[:, None]
        Gu = np.zeros((n, 7, 3))
        Gu[:, 0] = -dfn_du
        Gu[:, 1] = dft_du - tg * dfn_du
        Gu[:, 2] = -dft_du - tg * dfn_du
        Gu[:, 3, 1], Gu[:, 4, 1], Gu[:, 5, 2], Gu[:, 6, 2] = 1.0, -1.0, 1.0, -1.0
        return g, Gx, Gu
