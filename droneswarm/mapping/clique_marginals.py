"""Joint marginal covariances of many factors' keys from one elimination.

`gtsam.Marginals.jointMarginalCovariance` answers each query on its own: for two keys
in different branches of the Bayes tree it builds the joint Bayes net of their paths to
the root, about 0.1 s a query on a 5,000-pose 3D graph. Data snooping asks for the
joint of every accepted closure's two keys (hundreds on a large graph), which made it
cost half as much again as the whole merge.

Every factor's keys lie together in one clique of the Bayes tree (the clique where the
first of them is eliminated holds the others in its separator). A clique's conditional
x_F = R^-1 (d - S x_S) + R^-1 e, with e ~ N(0, I), gives the joint covariance of its
frontal and separator keys from the separator's, which its parent's joint holds:

    Sigma_FS = -R^-1 S Sigma_SS,  Sigma_FF = R^-1 R^-T - Sigma_FS (R^-1 S)^T

So one pass from the roots down to the cliques that are asked for answers every query;
each clique's joint is dropped once its children have used it. Results agree with
gtsam's to rounding (tests/mapping/test_clique_marginals.py), not bit for bit.

Cholesky squares the linearised system's condition number. A long graph held at one end
by a tight prior (ais2klinik: 15,115 poses, a 1e-6 prior, the far poses known only to
hundreds of metres) is full rank, yet gtsam's Cholesky calls it indeterminate: the Jacobian's
diagonal ratio 3e-9 becomes 1e-17 in the Hessian. `eliminate` then factors the same
ordering by Householder QR (the Jacobian's own conditioning) and refuses only a system
QR shows rank deficient (a free gauge: a diagonal under eps x dimension of the largest),
so "singular" keeps meaning singular. Only graphs Cholesky refuses take that path; the
others keep gtsam's Cholesky bits.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.linalg.lapack import dtrtri


@dataclass
class _Clique:
    keys: list[int]  # frontal keys, then separator keys (the conditional's order)
    offsets: dict[int, int]  # key -> first row of its block in this clique's joint
    n_frontal: int  # frontal dimension
    parent: int | None  # the parent clique's first frontal key
    r: np.ndarray  # (n_frontal, n_frontal) upper triangular
    s: np.ndarray  # (n_frontal, n_separator)


def _dims(values: gtsam.Values) -> dict[int, int]:
    zero = values.zeroVectors()
    return {int(k): int(zero.at(k).shape[0]) for k in values.keys()}


def _rows(offsets: dict[int, int], keys: Sequence[int], dims: dict[int, int]) -> np.ndarray:
    """The rows (and columns) of keys, in their order, in a joint laid out by offsets."""
    return np.concatenate([np.arange(offsets[int(k)], offsets[int(k)] + dims[int(k)])
                           for k in keys])


def _indeterminate(exc: RuntimeError) -> bool:
    return "Indeterminant" in str(exc) or "Indeterminate" in str(exc)


def eliminate(lin: gtsam.GaussianFactorGraph) -> gtsam.GaussianBayesTree:
    """gtsam's multifrontal Cholesky (COLAMD ordering); where it finds the system
    indeterminate, QR of the same ordering (see the module docstring). RuntimeError when
    QR shows the system rank deficient too."""
    try:
        return lin.eliminateMultifrontal()
    except RuntimeError as exc:
        if not _indeterminate(exc):
            raise
        return _qr(lin, exc)


def _qr(lin: gtsam.GaussianFactorGraph, refused: RuntimeError) -> gtsam.GaussianBayesTree:
    """QR of lin in COLAMD order, after Cholesky refused it (`refused`, raised again when
    QR shows the system rank deficient: a diagonal under eps x dimension x the largest)."""
    tree = lin.eliminateMultifrontal(gtsam.Ordering.OrderingType.COLAMD, gtsam.EliminateQR)
    diag: list[np.ndarray] = []
    seen: set[int] = set()
    for key in lin.keyVector():  # (a KeySet does not iterate)
        cond = tree[key].conditional()
        front = int(cond.firstFrontalKey())
        if front not in seen:
            seen.add(front)
            diag.append(np.abs(np.diag(np.asarray(cond.R(), dtype=float))))
    d = np.concatenate(diag) if diag else np.zeros(0)
    if d.size and not d.min() > d.max() * d.size * np.finfo(float).eps:
        raise refused  # rank deficient under QR as well: singular, as Cholesky said
    return tree


def _marginals(graph: gtsam.NonlinearFactorGraph,
               values: gtsam.Values) -> gtsam.Marginals | gtsam.GaussianBayesTree:
    """gtsam.Marginals of graph at values or, where its Cholesky finds the system
    indeterminate, the QR tree of `_qr`: both answer marginalCovariance(key) and
    jointMarginalCovariance(keys). RuntimeError when the system is singular."""
    try:
        return gtsam.Marginals(graph, values)
    except RuntimeError as exc:
        if not _indeterminate(exc):
            raise
        return _qr(graph.linearize(values), exc)


def marginal_covariance(graph: gtsam.NonlinearFactorGraph,
                        values: gtsam.Values) -> Callable[[int], np.ndarray]:
    """key -> its marginal covariance at values (`_marginals`)."""
    return _marginals(graph, values).marginalCovariance


def _gtsam_joints(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                  key_sets: Sequence[Sequence[int]]) -> list[np.ndarray]:
    """gtsam's own answer (`_marginals`), one query per set (the fallback)."""
    marginals = _marginals(graph, values)
    return [marginals.jointMarginalCovariance([int(k) for k in ks]).fullMatrix()
            for ks in key_sets]


class _Unsupported(Exception):
    """A conditional this pass does not read (a constrained noise model): use gtsam's."""


def joint_covariances(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                      key_sets: Sequence[Sequence[int]]) -> list[np.ndarray]:
    """The joint marginal covariance of each key set (the keys of one factor of graph,
    or any keys that share a clique), in the set's key order, at values.

    Returns one (sum of dims, sum of dims) array per set. A set whose keys share no
    clique (keys of no common factor, such as a factor not in graph) is answered by
    gtsam.Marginals, at its cost, and so is every set when the elimination holds a
    constrained (zero-sigma) conditional. Raises RuntimeError when the linearised graph
    is singular, as gtsam.Marginals does."""
    try:
        return _joint_covariances(graph, values, key_sets)
    except _Unsupported:
        return _gtsam_joints(graph, values, key_sets)


def _joint_covariances(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                       key_sets: Sequence[Sequence[int]]) -> list[np.ndarray]:
    lin = graph.linearize(values)
    tree = eliminate(lin)
    dims = _dims(values)
    cliques: dict[int, _Clique] = {}
    home: dict[int, int] = {}  # key -> first frontal key of the clique it is frontal in

    def clique_of(key: int) -> int:
        if key in home:
            return home[key]
        c = tree[key]
        cond = c.conditional()
        first = int(cond.firstFrontalKey())
        if first not in cliques:
            model = cond.get_model()  # Cholesky's: none; QR's: unit
            if model is not None and not isinstance(model, gtsam.noiseModel.Unit):
                raise _Unsupported  # constrained
            r = np.asarray(cond.R(), dtype=float)
            keys = [int(k) for k in cond.keys()]
            offsets: dict[int, int] = {}
            at, nf, n_front = 0, r.shape[0], 0
            for k in keys:
                offsets[k] = at
                at += dims[k]
                if at <= nf:
                    n_front += 1
            parent = None if c.isRoot() else int(c.parent().conditional().firstFrontalKey())
            cliques[first] = _Clique(keys, offsets, nf, parent, r, np.asarray(cond.S(), float))
            for k in keys[:n_front]:
                home[k] = first
        home[key] = first
        return first

    wanted: dict[int, list[int]] = {}  # clique -> indices of the key sets it answers
    out: list[np.ndarray | None] = [None] * len(key_sets)
    apart: list[int] = []
    for i, ks in enumerate(key_sets):
        for k in ks:
            cid = clique_of(int(k))
            if all(int(j) in cliques[cid].offsets for j in ks):
                wanted.setdefault(cid, []).append(i)
                break
        else:
            apart.append(i)
    if apart:
        for i, joint in zip(apart, _gtsam_joints(graph, values, [key_sets[i] for i in apart]),
                            strict=True):
            out[i] = joint
    # the cliques on a path from a root to one asked for, and their children among them
    children: dict[int, list[int]] = {}
    roots: list[int] = []
    marked: set[int] = set()
    for cid in wanted:
        while cid not in marked:
            marked.add(cid)
            parent = cliques[cid].parent
            if parent is None:
                roots.append(cid)
                break
            clique_of(parent)
            children.setdefault(parent, []).append(cid)
            cid = parent
    joints: dict[int, np.ndarray] = {}
    left = {cid: len(kids) for cid, kids in children.items()}  # children not yet computed
    stack = sorted(roots, reverse=True)
    while stack:  # depth first, so a joint lives only while its subtree is being done
        cid = stack.pop()
        cl = cliques[cid]
        joints[cid] = _joint(cl, None if cl.parent is None else
                             (cliques[cl.parent], joints[cl.parent]), dims)
        for i in wanted.get(cid, ()):
            idx = _rows(cl.offsets, key_sets[i], dims)
            out[i] = joints[cid][np.ix_(idx, idx)]
        if cl.parent is not None:
            left[cl.parent] -= 1
            if left[cl.parent] == 0:
                del joints[cl.parent]
        if cid in children:
            stack.extend(sorted(children[cid], reverse=True))
        else:
            del joints[cid]
    return [o for o in out if o is not None]


def _joint(cl: _Clique, parent: tuple[_Clique, np.ndarray] | None,
           dims: dict[int, int]) -> np.ndarray:
    """(n, n) joint covariance of cl's keys (frontal then separator)."""
    r_inv, info = dtrtri(cl.r, lower=0)  # LAPACK directly: scipy's wrapper costs more
    if info != 0:  # on these small blocks than the inverse itself
        raise RuntimeError(f"joint_covariances: a singular conditional (dtrtri info {info})")
    if parent is None or cl.s.shape[1] == 0:
        return r_inv @ r_inv.T
    pc, pj = parent
    sep = [k for k in cl.keys if cl.offsets[k] >= cl.n_frontal]
    idx = _rows(pc.offsets, sep, dims)
    s_ss = pj[np.ix_(idx, idx)]
    x = r_inv @ cl.s
    s_fs = -x @ s_ss
    s_ff = r_inv @ r_inv.T - s_fs @ x.T
    return np.block([[s_ff, s_fs], [s_fs.T, s_ss]])
