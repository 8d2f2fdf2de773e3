"""Sparse NLP assembly from per-stage blocks, for IPOPT through ``casadi.nlpsol``.

An NLP whose constraints are ``N`` copies of one small stage function ``g_k = G(w_k, q_k)`` of
local variables ``w_k = z[idx[:, k]]`` and stage parameters ``q_k``, plus a small global part
``e(z, P)`` and an objective ``f(z)``: the stage function's Jacobian and the Hessian of its
Lagrangian term are small SX Functions, mapped over the stages and scattered into the global sparse
matrices (given to ``nlpsol`` as ``jac_g`` and ``hess_lag``).  Nothing of the size of the whole NLP
is expanded to SX, so building takes a fraction of a second and the derivatives are exact.

Structured Hessians: the stage constraints' second derivatives (for a shooting transcription:
those of the integrator, by far the dearest part) can be taken from a cheaper stand-in expression
of the same size (``hessian="first-order"``, ``StageBlock.g_curvature``) or left out
(``hessian="gauss-newton"``); the objective's and the global constraints' stay exact.  The stage
Jacobian can likewise come from the caller (``StageBlock.jac``) when it has a cheaper exact form.

Nothing here knows what the variables mean.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tailsitter_opt._jit import compile_function

__all__ = ["StageBlock", "GlobalBlock", "StructuredNLP", "build_structured_nlp", "HESSIANS", "SOLVERS"]

HESSIANS = ("exact", "first-order", "gauss-newton", "limited-memory")
SOLVERS = ("ipopt", "fatrop")


@dataclass(frozen=True)
class StageBlock:
    """The repeated part: ``g_k = G(w_k, q_k)`` for k = 0..N-1.

    Attributes
    ----------
    w, q : SX
        Local variables and stage parameters (columns).
    g : SX
        Stage constraints (column) in ``w`` and ``q``.
    idx : ndarray (nw, N)
        Global index of every local variable of every stage.
    q_of_p : callable
        ``P (MX) -> Q (MX, nq x N)``: the stage parameters of all stages from the NLP parameters.
    lbg, ubg : ndarray
        Bounds of one stage's constraints.
    g_curvature : SX, optional
        Same size as ``g``: an expression whose Hessian stands in for that of ``g`` with
        ``hessian="first-order"`` (e.g. the first-order term of an integrator).
    jac : SX, optional
        The Jacobian ``dg/dw`` if the caller has a cheaper exact expression of it (else
        differentiated here).
    """

    w: ca.SX
    q: ca.SX
    g: ca.SX
    idx: np.ndarray
    q_of_p: object
    lbg: np.ndarray
    ubg: np.ndarray
    g_curvature: ca.SX | None = None
    jac: ca.SX | None = None


@dataclass(frozen=True)
class GlobalBlock:
    """The small global part in SX over the whole ``z``: objective ``f`` and constraints ``e``."""

    z: ca.SX
    p: ca.SX
    f: ca.SX
    e: ca.SX
    lbe: np.ndarray
    ube: np.ndarray


@dataclass(frozen=True)
class StructuredNLP:
    """An IPOPT solver over the assembled NLP, and its constraint bounds."""

    solver: object
    lbg: np.ndarray
    ubg: np.ndarray
    nz: int
    build_s: float


def _scatter(nrow, ncol, blocks):
    """Blocks ``(values MX column, rows, cols, positions)`` -> one sparse MX, duplicates summed."""
    rows = np.concatenate([b[1] for b in blocks]).astype(np.int64)
    cols = np.concatenate([b[2] for b in blocks]).astype(np.int64)
    sp, mp = ca.Sparsity.triplet(nrow, ncol, rows.tolist(), cols.tolist(), True)
    vals = ca.vertcat(*[b[0] for b in blocks])
    sel = np.concatenate([b[3] for b in blocks])
    A = ca.DM(ca.Sparsity.triplet(sp.nnz(), vals.numel(), list(map(int, mp)), sel.tolist()), 1.0)
    return ca.MX(sp, ca.mtimes(A, vals))


def _triplet(f):
    return (np.asarray(a) for a in f.sparsity_out(0).get_triplet())


@dataclass(frozen=True)
class _StageFunctions:
    G: ca.Function
    J: ca.Function
    H: ca.Function | None


def _stage_functions(stage, hessian, jit):
    lam = ca.SX.sym("lam", stage.g.numel())
    G = ca.Function("G_k", [stage.w, stage.q], [stage.g])
    J = ca.Function("J_k", [stage.w, stage.q], [ca.jacobian(stage.g, stage.w) if stage.jac is None else stage.jac])
    H = None
    if hessian in ("exact", "first-order"):
        gh = stage.g if hessian == "exact" or stage.g_curvature is None else stage.g_curvature
        H = ca.Function("H_k", [stage.w, stage.q, lam], [ca.hessian(ca.dot(lam, gh), stage.w)[0]])
    if jit:     # gcc -O1, cached on disk (cold: ~100 s for a shooting H_k + J_k)
        J = compile_function(J, flags=("-O1",))
        H = compile_function(H, flags=("-O1",)) if H is not None else None
    return _StageFunctions(G, J, H)


def _lagrangian_hessian(sf, Wm, Q, idx, mg, N, Eh, z, P, lf, lg):
    blocks, off = [], 0
    if sf.H is not None:
        rH, cH = _triplet(sf.H)
        LAM = ca.reshape(lg[:mg * N], mg, N)
        Hm = sf.H.map(N, "serial")(Wm, Q, LAM)
        kk = np.repeat(np.arange(N), rH.size)
        gr, gc = idx[np.tile(rH, N), kk], idx[np.tile(cH, N), kk]
        up = np.flatnonzero(gr <= gc)
        blocks.append((Hm.nz[:], gr[up], gc[up], up))
        off = rH.size * N
    rEh, cEh = _triplet(Eh)
    blocks.append((Eh(z, P, lf, lg[mg * N:]).nz[:], rEh, cEh, off + np.arange(rEh.size)))
    return _scatter(z.numel(), z.numel(), blocks)


def _ipopt_options(max_iter, tol, verbose, warm_options, extra):
    opts = {"print_time": False, "record_time": True, "ipopt.print_level": 5 if verbose else 0,
            "ipopt.sb": "yes", "ipopt.max_iter": int(max_iter), "ipopt.tol": float(tol),
            "ipopt.linear_solver": "mumps", "ipopt.mu_strategy": "adaptive",
            # MUMPS' own scaling/permutation hurts on a scaled NLP (measured on the transition:
            # 10 vs 450 iterations on the same problem)
            "ipopt.mumps_permuting_scaling": 0, "ipopt.mumps_scaling": 0}
    opts.update(warm_options or {})
    for k, v in (extra or {}).items():
        opts[k if k.startswith("ipopt.") or k in ("print_time",) else f"ipopt.{k}"] = v
    return opts


def _fatrop_options(max_iter, tol, verbose, warm, extra, structure):
    """nlpsol options of fatrop with the stage structure given explicitly (``structure_detection="manual"``)."""
    nx, nu, ng = (list(map(int, v)) for v in structure)
    fo = {"tol": float(tol), "max_iter": int(max_iter), "print_level": 5 if verbose else 0}
    if warm:
        fo["mu_init"] = 1e-3
    for k, v in (extra or {}).items():
        fo[k[len("fatrop."):] if k.startswith("fatrop.") else k] = v
    return {"print_time": False, "record_time": True, "structure_detection": "manual", "N": len(nx) - 1,
            "nx": nx, "nu": nu, "ng": ng, "fatrop": fo}


def build_structured_nlp(stage: StageBlock, glob: GlobalBlock, *, hessian="exact", derivatives="structured",
                         jit=False, max_iter=1000, tol=1e-6, verbose=False, warm_options=None,
                         ipopt_options=None, name="nlp", solver="ipopt", structure=None) -> StructuredNLP:
    """Assemble the NLP and its derivatives and build the IPOPT solver.

    Parameters
    ----------
    stage : StageBlock
    glob : GlobalBlock
    hessian : {"exact", "first-order", "gauss-newton", "limited-memory"}
        Exact Hessian of the Lagrangian; with the stage term from ``stage.g_curvature``; without
        the stage term; or IPOPT's L-BFGS.
    derivatives : {"structured", "expand"}
        Mapped per-stage derivatives (default), or the whole NLP expanded to SX by ``nlpsol``
        (the flat baseline; exact Hessian only).
    jit : bool
        Compile the per-stage Jacobian and Hessian with gcc (cached on disk).
    max_iter, tol, verbose : IPOPT iteration limit, tolerance, log.
    warm_options, ipopt_options : dict, optional
        IPOPT options for a warm start, and the user's extra options (applied last; with
        fatrop, fatrop's own options).
    solver : {"ipopt", "fatrop"}
        IPOPT (a general sparse NLP) or fatrop (a stage-structured interior-point method).
    structure : (nx, nu, ng), optional
        With fatrop: the states, controls and non-dynamic constraints of each of the ``K + 1``
        stages.  The variables must then be ordered ``x_0, u_0, x_1, u_1, ..., x_K`` and the
        constraints ``[x_1 - F_0(x_0, u_0), path_0, x_2 - F_1(x_1, u_1), path_1, ..., path_K]``,
        i.e. each stage block ``g_k`` starts with its gap-closing rows and the global block is the
        last stage's constraints.
    """
    t0 = time.perf_counter()
    if hessian not in HESSIANS:
        raise ValueError(f"hessian must be one of {HESSIANS}, got {hessian!r}")
    if derivatives not in ("structured", "expand"):
        raise ValueError(f"derivatives must be 'structured' or 'expand', got {derivatives!r}")
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if solver == "fatrop" and (structure is None or derivatives != "structured"
                               or hessian in ("limited-memory", "gauss-newton")):
        raise ValueError("solver='fatrop' needs the stage structure, structured derivatives and an exact or "
                         "first-order Hessian")
    N = stage.idx.shape[1]
    nz, nw, mg = glob.z.numel(), stage.idx.shape[0], stage.g.numel()
    sf = _stage_functions(stage, hessian, jit)
    zs, Ps = glob.z, glob.p
    lf_s, le_s = ca.SX.sym("lam_f"), ca.SX.sym("lam_e", glob.e.numel())
    Ej = ca.Function("E_jac", [zs, Ps], [ca.jacobian(glob.e, zs)])
    Eh = ca.Function("E_hess", [zs, Ps, lf_s, le_s],
                     [ca.triu(ca.hessian(lf_s * glob.f + ca.dot(le_s, glob.e), zs)[0])])
    ng = mg * N + glob.e.numel()
    z, P = ca.MX.sym("z", nz), ca.MX.sym("P", Ps.numel())
    lf, lg = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
    Wm = ca.reshape(z[stage.idx.ravel("F").tolist()], nw, N)
    Q = stage.q_of_p(P)
    g_all = ca.vertcat(ca.vec(sf.G.map(N, "serial")(Wm, Q)), ca.Function("E", [zs, Ps], [glob.e])(z, P))
    fF = ca.Function("f", [zs], [glob.f])
    gfF = ca.Function("grad_f", [zs], [glob.f, ca.gradient(glob.f, zs)])
    if solver == "fatrop":
        return _build_fatrop(sf, stage, glob, Wm, Q, N, mg, Ej, Eh, gfF, fF, g_all, z, P, lf, lg, ng,
                             _fatrop_options(max_iter, tol, verbose, bool(warm_options), ipopt_options, structure),
                             name, t0)
    opts = _ipopt_options(max_iter, tol, verbose, warm_options, ipopt_options)
    if derivatives == "expand":
        if hessian == "gauss-newton":
            raise ValueError("hessian='gauss-newton' needs derivatives='structured'")
        opts["expand"] = True
    else:
        jac = _scatter_jacobian(sf, Wm, Q, stage.idx, mg, N, Ej, z, P, ng)
        opts["jac_g"] = ca.Function("nlp_jac_g", [z, P], [g_all, jac], ["x", "p"], ["g", "jac_g_x"])
        opts["grad_f"] = ca.Function("nlp_grad_f", [z, P], list(gfF(z)), ["x", "p"], ["f", "grad_f_x"])
        if hessian != "limited-memory":
            hess = _lagrangian_hessian(sf, Wm, Q, stage.idx, mg, N, Eh, z, P, lf, lg)
            opts["hess_lag"] = ca.Function("nlp_hess_l", [z, P, lf, lg], [hess], ["x", "p", "lam_f", "lam_g"],
                                           ["triu_hess_gamma_x_x"])
    if hessian == "limited-memory":
        opts["ipopt.hessian_approximation"] = "limited-memory"
    solver = ca.nlpsol(name, "ipopt", {"x": z, "p": P, "f": fF(z), "g": g_all}, opts)
    lbg = np.concatenate([np.tile(stage.lbg, N), glob.lbe])
    ubg = np.concatenate([np.tile(stage.ubg, N), glob.ube])
    return StructuredNLP(solver, lbg, ubg, nz, time.perf_counter() - t0)


def _scatter_jacobian(sf, Wm, Q, idx, mg, N, Ej, z, P, ng):
    rJ, cJ = _triplet(sf.J)
    Jm = sf.J.map(N, "serial")(Wm, Q)
    kk = np.repeat(np.arange(N), rJ.size)
    blk_J = (Jm.nz[:], np.tile(rJ, N) + mg * kk, idx[np.tile(cJ, N), kk], np.arange(rJ.size * N))
    rE, cE = _triplet(Ej)
    blk_E = (Ej(z, P).nz[:], rE + mg * N, cE, rJ.size * N + np.arange(rE.size))
    return _scatter(ng, z.numel(), [blk_J, blk_E])


def _build_fatrop(sf, stage, glob, Wm, Q, N, mg, Ej, Eh, gfF, fF, g_all, z, P, lf, lg, ng, opts, name, t0):
    """fatrop over the same structured derivatives: the Lagrangian's gradient and full Hessian
    (fatrop's oracle signature), the constraint Jacobian as for IPOPT."""
    jac = _scatter_jacobian(sf, Wm, Q, stage.idx, mg, N, Ej, z, P, ng)
    hess = ca.triu2symm(_lagrangian_hessian(sf, Wm, Q, stage.idx, mg, N, Eh, z, P, lf, lg))
    grad_f = gfF(z)[1]
    # fatrop takes no derivative options: the Functions go into the oracle's function cache,
    # under the names fatrop looks them up by
    opts["cache"] = {
        "nlp_jac_g": ca.Function("nlp_jac_g", [z, P], [g_all, jac], ["x", "p"], ["g", "jac_g_x"]),
        "nlp_grad_f": ca.Function("nlp_grad_f", [z, P], [grad_f], ["x", "p"], ["grad_f_x"]),
        # the Lagrangian's gradient by reverse mode through the mapped stages (not J' lam: that
        # would evaluate the whole Jacobian again in every Hessian call)
        "nlp_hess_l": ca.Function("nlp_hess_l", [z, P, lf, lg], [lf * grad_f + ca.jtimes(g_all, z, lg, True), hess],
                                  ["x", "p", "lam_f", "lam_g"], ["grad_gamma_x", "hess_gamma_x_x"])}
    solver = ca.nlpsol(name, "fatrop", {"x": z, "p": P, "f": fF(z), "g": g_all}, opts)
    lbg = np.concatenate([np.tile(stage.lbg, N), glob.lbe])
    ubg = np.concatenate([np.tile(stage.ubg, N), glob.ube])
    return StructuredNLP(solver, lbg, ubg, z.numel(), time.perf_counter() - t0)
