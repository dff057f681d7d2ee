"""Packed buffers of the compiled steps: what :mod:`.plain_step` and :mod:`.step_qp`'s
``TubeStep`` share.

numba's dispatch unboxes every array argument at every call (~0.2 us each on the
machine of benchmarks/README.md's i27o section), so a compiled step's arrays are
views of a few flat buffers (one per dtype), cut in the kernel by one layout
function per step. Both layouts begin alike, and that beginning is cut and filled
here once: the float64 buffer's head (the chain's and the constraint's constants,
the box's limits) and daqp's structs in the int64 buffer, and the order of
:func:`~.step_terms.world_step_terms`' constants rebuilt from those views.
"""

from __future__ import annotations

from numba import njit

#: daqp's struct sizes in 8-byte words (:class:`~.daqp_native.DaqpBuffers`' order:
#: the problem, the settings, the result, the workspace).
DAQP_STRUCT_WORDS = (10, 17, 8, 41)


@njit(cache=True)
def take(flat, start, size):
    """flat[start:start + size] and the next start."""
    return flat[start : start + size], start + size


@njit(cache=True)
def cut_constants(f64, n, m):
    """The head of a packed float64 buffer, from offset 0, for n joints and m
    constraint rows: the constants ((R_pre (n + 1, 3, 3), p_pre (n + 1, 3), axes
    (n, 3), p_KC (3)), D_W (3, m), p_WC0 (3)) of
    :func:`~.step_terms.world_step_terms`, the box's limits (q_lower, q_upper [rad],
    speed_limit [rad/s], n each), and the next offset."""
    o = 0
    R_pre, o = take(f64, o, (n + 1) * 9)
    p_pre, o = take(f64, o, (n + 1) * 3)
    axes, o = take(f64, o, n * 3)
    p_KC, o = take(f64, o, 3)
    D_W, o = take(f64, o, 3 * m)
    p_WC0, o = take(f64, o, 3)
    chain = (R_pre.reshape((n + 1, 3, 3)), p_pre.reshape((n + 1, 3)), axes.reshape((n, 3)), p_KC)
    q_lower, o = take(f64, o, n)
    q_upper, o = take(f64, o, n)
    speed_limit, o = take(f64, o, n)
    return (chain, D_W.reshape((3, m)), p_WC0), (q_lower, q_upper, speed_limit), o


@njit(cache=True)
def cut_daqp_structs(i64):
    """daqp's four structs (:data:`DAQP_STRUCT_WORDS`) from offset 0 of a packed
    int64 buffer, and the next offset."""
    w = 0
    problem, w = take(i64, w, DAQP_STRUCT_WORDS[0])
    settings, w = take(i64, w, DAQP_STRUCT_WORDS[1])
    result, w = take(i64, w, DAQP_STRUCT_WORDS[2])
    workspace, w = take(i64, w, DAQP_STRUCT_WORDS[3])
    return (problem, settings, result, workspace), w


def term_scalars(term_constants: tuple) -> tuple:
    """The scalars of :func:`~.step_terms.world_step_terms`' constants (a
    :meth:`~.step_terms.WorldTerms.term_constants` tuple): (T, weight_k, weight_r,
    want_k, want_r, kink_branch, k), what a packed step passes beside its buffers;
    :func:`term_constants` puts them back in the kernel's order."""
    return (*term_constants[:6], term_constants[9])


@njit(cache=True)
def term_constants(scalars, constants):
    """:func:`~.step_terms.world_step_terms`' constants in its order from
    :func:`term_scalars`' tuple and :func:`cut_constants`' views."""
    T, weight_k, weight_r, want_k, want_r, kink_branch, k = scalars
    (R_pre, p_pre, axes, p_KC), D_W, p_WC0 = constants
    return (
        T,
        weight_k,
        weight_r,
        want_k,
        want_r,
        kink_branch,
        R_pre,
        p_pre,
        axes,
        k,
        p_KC,
        D_W,
        p_WC0,
    )


def fill_constants(constants, limits, chain, D_W, p_WC0, box) -> None:
    """Copy a law's constants into the views :func:`cut_constants` returned: the
    chain (``R_pre``, ``p_pre``, ``axes``, ``p_KC`` attributes), the constraint's
    ``D_W`` and ``p_WC0``, and ``box`` = (q_lower, q_upper, speed_limit, ...)."""
    (R_pre, p_pre, axes, p_KC), D_W_view, p_WC0_view = constants
    for target, source in (
        (R_pre, chain.R_pre),
        (p_pre, chain.p_pre),
        (axes, chain.axes),
        (p_KC, chain.p_KC),
        (D_W_view, D_W),
        (p_WC0_view, p_WC0),
        *zip(limits, box[:3], strict=True),
    ):
        target[...] = source
