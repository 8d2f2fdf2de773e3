"""Transcriptions of the continuous dynamics: one method object per scheme.

A method object says what one interval of the grid contributes to the NLP: its inner variables
(collocation states; none for shooting) and its constraints (collocation defects and the state at
the interval's end, which the caller equates with the next node).  Both work on scaled variables
``z = x / Sx`` in normalised time ``s`` in [0, 1] (the duration ``T`` is a variable), on any
augmented dynamics ``f_aug(x, u, T, s, p)`` = ``T dx/dt``: they know nothing of tail-sitters.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["Collocation", "MultipleShooting", "as_method", "METHODS"]

METHODS = ("collocation", "shooting")


@dataclass(frozen=True)
class Collocation:
    """Direct collocation on Legendre points.

    Parameters
    ----------
    degree : int
        Degree of the state polynomial on each interval (number of collocation points), 1..9.
        Degree 2 (the default) is of order 4 at the nodes.

    Notes
    -----
    On each interval the state is the polynomial through the node and ``degree`` inner points;
    the defects ``h f(x_j) - x'(tau_j)`` vanish at the inner points and the polynomial's end value
    is the next node.
    """

    degree: int = 2
    name = "collocation"

    def hessian_for(self, N: int, state_bounds: bool = False) -> str:
        """The default Hessian: exact (it is cheap here)."""
        return "exact"

    def __post_init__(self):
        if isinstance(self.degree, bool) or int(self.degree) != self.degree or not 1 <= int(self.degree) <= 9:
            raise ValueError(f"degree must be an integer in 1..9, got {self.degree}")
        object.__setattr__(self, "degree", int(self.degree))

    @property
    def tau(self) -> np.ndarray:
        """Inner points of an interval in [0, 1] (without the start 0)."""
        return np.array(ca.collocation_points(self.degree, "legendre"))

    def n_inner(self) -> int:
        """Inner state copies per interval (collocation points)."""
        return self.degree

    def describe(self, N: int) -> dict:
        """The transcription's fields of :attr:`Trajectory.problem`."""
        return {"method": self.name, "degree": self.degree, "substeps": None}

    def curvature(self, f_aug, na: int, nu: int, N: int, Sx) -> ca.Function:
        """The interval function whose Hessian is used with ``hessian="first-order"``: the interval
        itself (the collocation Hessian is cheap and exact)."""
        return self.interval(f_aug, na, nu, N, Sx)

    def interval(self, f_aug, na: int, nu: int, N: int, Sx) -> ca.Function:
        """``(zk, zc, uk, T, sk, p) -> (defects, z_end)`` of one interval of a grid of ``N``."""
        d, h = self.degree, 1.0 / N
        tau = [0.0] + list(self.tau)
        # Lagrange basis L_r on [0, tau_1..tau_d]: C[r, j-1] = L_r'(tau_j), D[r] = L_r(1)
        C, D, _ = (np.array(m) for m in ca.collocation_coeff(list(self.tau)))
        D = D.ravel()
        zk, uk, T, sk, pk = ca.SX.sym("zk", na), ca.SX.sym("uk", nu), ca.SX.sym("T"), ca.SX.sym("sk"), ca.SX.sym("p")
        zc = ca.SX.sym("zc", na, d)
        xc = [zk * Sx] + [zc[:, j] * Sx for j in range(d)]
        defects = []
        for j in range(1, d + 1):
            xp = sum((C[r, j - 1] * xc[r] for r in range(d + 1)), ca.SX.zeros(na))
            defects.append((h * f_aug(xc[j], uk, T, sk + h * tau[j], pk) - xp) / Sx)
        xend = sum((D[r] * xc[r] for r in range(d + 1)), ca.SX.zeros(na))
        return ca.Function("interval", [zk, ca.reshape(zc, -1, 1), uk, T, sk, pk], [ca.vertcat(*defects), xend / Sx])


@dataclass(frozen=True)
class MultipleShooting:
    """Multiple shooting: explicit Runge-Kutta steps of the dynamics over each interval.

    Parameters
    ----------
    substeps : int or None
        Integrator steps per interval; None: 1 for ``N >= 40``, else 2.  (The independent
        fine-integration check of every result guards the accuracy either way.)
    integrator : {"rk4"}
        The classical fourth-order Runge-Kutta scheme.
    jacobian : {"sensitivities", "ad"}
        How the exact Jacobian of an interval is formed: by forward sensitivities through the
        Runge-Kutta stages (default, half the operations) or by differentiating the unrolled
        steps (the 0.1 way, kept as the benchmark's baseline).

    Notes
    -----
    The default Hessian for shooting on grids of ``N >= 40`` is ``"first-order"``: exact for the
    objective, the end conditions and the path constraints; for the interval constraints, the
    Hessian of the integrator's first-order term ``h f(x_k, u_k, T)`` (that of RK4 is
    ``h f'' + O(h^2)`` relative to it).  One Hessian evaluation then costs about a twelfth of the
    exact one, for a few more IPOPT iterations and the same solution (measured, hover to 12 deg,
    minimum time, N = 100: 16 instead of 14 iterations, 0.86 s instead of 2.7 s of IPOPT CPU time).
    Along arcs where a bound on the pitch rate is active it converges much more slowly (pitch rate
    <= 90 deg/s: 202 instead of 38 iterations, 10.9 s instead of 7.0 s; with PWM in [0.1, 0.8]
    too: 49 instead of 30, 2.7 s instead of 6.0 s), and on coarser grids the neglected terms are
    larger (at N = 20 with those bounds it did not converge in 300 iterations); so with a
    pitch-rate or angle-of-attack bound, and below N = 40, the exact Hessian is the default.
    """

    substeps: int | None = None
    integrator: str = "rk4"
    jacobian: str = "sensitivities"
    name = "shooting"

    def hessian_for(self, N: int, state_bounds: bool = False) -> str:
        """The default Hessian on a grid of ``N`` intervals: ``"first-order"`` for ``N >= 40`` without
        bounds on a rate or the angle of attack (``state_bounds``), else exact."""
        return "first-order" if N >= 40 and not state_bounds else "exact"

    def __post_init__(self):
        if self.substeps is not None:
            if isinstance(self.substeps, bool) or int(self.substeps) != self.substeps or int(self.substeps) < 1:
                raise ValueError(f"substeps must be an integer >= 1 or None, got {self.substeps}")
            object.__setattr__(self, "substeps", int(self.substeps))
        if self.integrator != "rk4":
            raise ValueError(f"integrator must be 'rk4', got {self.integrator!r}")
        if self.jacobian not in ("sensitivities", "ad"):
            raise ValueError(f"jacobian must be 'sensitivities' or 'ad', got {self.jacobian!r}")

    def steps(self, N: int) -> int:
        """Integrator steps per interval on a grid of ``N`` intervals."""
        return self.substeps if self.substeps is not None else (1 if N >= 40 else 2)

    def n_inner(self) -> int:
        """Inner state copies per interval (none)."""
        return 0

    def describe(self, N: int) -> dict:
        """The transcription's fields of :attr:`Trajectory.problem`."""
        return {"method": self.name, "degree": None, "substeps": self.steps(N)}

    def curvature(self, f_aug, na: int, nu: int, N: int, Sx) -> ca.Function:
        """The interval function whose Hessian stands in for that of :meth:`interval` with
        ``hessian="first-order"``: one explicit Euler step (the integrator's first-order term)."""
        return _euler_curvature(f_aug, na, nu, N, Sx)

    def interval_jacobian(self, f_aug, na: int, nu: int, N: int, Sx) -> ca.Function:
        """``(zk, uk, T, sk, p) -> (z_end, d z_end / d[zk, uk, T])`` by forward sensitivities.

        The sensitivities are propagated through the same Runge-Kutta stages as the state
        (``dk_j = f_x(x_j) dx_j + f_(u,T)(x_j)``), so the result is the exact Jacobian of
        :meth:`interval`; it takes half the operations of differentiating the unrolled steps.
        """
        M = self.steps(N)
        hh = 1.0 / N / M
        zk, uk, T, sk, pk = ca.SX.sym("zk", na), ca.SX.sym("uk", nu), ca.SX.sym("T"), ca.SX.sym("sk"), ca.SX.sym("p")
        xs = ca.SX.sym("x", na)
        fa = f_aug(xs, uk, T, sk, pk)
        FJ = ca.Function("f_jac", [xs, uk, T, sk, pk], [fa, ca.jacobian(fa, xs), ca.jacobian(fa, ca.vertcat(uk, T))])
        Zx = ca.SX.zeros(na, na)

        def stage(xi, Si, si):
            f, Jx, Jw = FJ(xi, uk, T, si, pk)
            return f, ca.mtimes(Jx, Si) + ca.horzcat(Zx, Jw)
        xi = zk * Sx
        Si = ca.horzcat(ca.diag(Sx), ca.SX.zeros(na, nu + 1))
        for i in range(M):
            si = sk + i * hh
            k1, d1 = stage(xi, Si, si)
            k2, d2 = stage(xi + hh / 2 * k1, Si + hh / 2 * d1, si + hh / 2)
            k3, d3 = stage(xi + hh / 2 * k2, Si + hh / 2 * d2, si + hh / 2)
            k4, d4 = stage(xi + hh * k3, Si + hh * d3, si + hh)
            xi = xi + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            Si = Si + hh / 6 * (d1 + 2 * d2 + 2 * d3 + d4)
        return ca.Function("interval_jac", [zk, uk, T, sk, pk], [xi / Sx, Si / ca.repmat(Sx, 1, na + nu + 1)])

    def interval(self, f_aug, na: int, nu: int, N: int, Sx) -> ca.Function:
        """``(zk, zc (empty), uk, T, sk, p) -> (no defects, z_end)`` of one interval of a grid of ``N``."""
        M = self.steps(N)
        hh = 1.0 / N / M
        zk, uk, T, sk, pk = ca.SX.sym("zk", na), ca.SX.sym("uk", nu), ca.SX.sym("T"), ca.SX.sym("sk"), ca.SX.sym("p")
        xi = zk * Sx
        for i in range(M):
            si = sk + i * hh
            k1 = f_aug(xi, uk, T, si, pk)
            k2 = f_aug(xi + hh / 2 * k1, uk, T, si + hh / 2, pk)
            k3 = f_aug(xi + hh / 2 * k2, uk, T, si + hh / 2, pk)
            k4 = f_aug(xi + hh * k3, uk, T, si + hh, pk)
            xi = xi + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function("interval", [zk, ca.SX.sym("zc", 0), uk, T, sk, pk], [ca.SX.zeros(0), xi / Sx])


def _euler_curvature(f_aug, na, nu, N, Sx):
    """``(zk, zc (empty), uk, T, sk, p) -> (no defects, z_k + h f(x_k) / Sx)``: one explicit Euler step.

    Its second derivatives are those of the first-order term of any one-step integrator over the
    interval (``h f``); the integrator's own are ``h f'' + O(h^2)`` relative to them.
    """
    h = 1.0 / N
    zk, uk, T, sk, pk = ca.SX.sym("zk", na), ca.SX.sym("uk", nu), ca.SX.sym("T"), ca.SX.sym("sk"), ca.SX.sym("p")
    xe = zk + h * f_aug(zk * Sx, uk, T, sk, pk) / Sx
    return ca.Function("interval_curvature", [zk, ca.SX.sym("zc", 0), uk, T, sk, pk], [ca.SX.zeros(0), xe])


def as_method(method, degree=2, substeps=None):
    """A method object, or ``"collocation"`` / ``"shooting"`` with the legacy ``degree``/``substeps``."""
    if isinstance(method, (Collocation, MultipleShooting)):
        return method
    if method == "collocation":
        return Collocation(degree=degree)
    if method == "shooting":
        return MultipleShooting(substeps=substeps)
    raise ValueError(f"method must be 'collocation', 'shooting', Collocation(...) or MultipleShooting(...), "
                     f"got {method!r}")
