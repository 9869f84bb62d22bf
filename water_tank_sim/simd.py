"""Vector candidate tests of the neighbour search: hits stored compressed."""
# The search's inner loop tests a particle a against a run of candidate slots b and appends
# each hit to a's list. In plain Numba the append (a store whose position depends on the
# previous hits) keeps LLVM from vectorising the distance test. Here the same float expression
#     ((xa - x_b)^2 + (ya - y_b)^2) + (za - z_b)^2 < rr
# runs on LANES candidates in one vector (hit_mask), without contraction into FMA (the
# rounding of the scalar test and of the brute force, so the pair set is identical), lanes at
# or past the run's end masked off. The hits go out in lane order with
# llvm.masked.compressstore (store_pairs, store_partners): one vpcompress with AVX-512, per-lane
# conditional stores elsewhere (same result). The gain: docs/decisions.md.
#
# Callers must make LANES - 1 slots past every run readable: the sorted copies they read
# (positions, radii, original indices) carry LANES padding slots.
# Numba's cache keys a kernel on its own file only: after editing this one, delete the cached
# kernels that use it (`make clean`), or they keep the old code.
from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

LANES = 8

_F64 = ir.DoubleType()
_I32 = ir.IntType(32)
_I64 = ir.IntType(64)
_MASK = ir.IntType(LANES)
_VD = ir.VectorType(_F64, LANES)
_VI = ir.VectorType(_I32, LANES)
_VL = ir.VectorType(_I64, LANES)
_VB = ir.VectorType(ir.IntType(1), LANES)


def _splat(builder, v, ty):
    u = builder.insert_element(ir.Constant(ty, ir.Undefined), v, ir.Constant(_I32, 0))
    return builder.shuffle_vector(u, ir.Constant(ty, ir.Undefined),
                                  ir.Constant(_VI, [0] * LANES))


def _vload(builder, ptr, index, ty):
    """LANES elements from ptr[index] on (element alignment only)."""
    p = builder.bitcast(builder.gep(ptr, [index]), ty.as_pointer())
    return builder.load(p, align=8)


def _data(context, builder, aryty, value):
    return context.make_array(aryty)(context, builder, value=value)


def _mask_codegen(radii: bool):
    def codegen(context, builder, signature, args):
        if radii:
            axyz, asr, b, xa, ya, za, ra, extra, hi = args
        else:
            axyz, b, xa, ya, za, rr, hi = args
        # xyz: (3, m) C-contiguous, so row c starts at c * m.
        xyz = _data(context, builder, signature.args[0], axyz)
        m = cgutils.unpack_tuple(builder, xyz.shape, 2)[1]
        dx = builder.fsub(_splat(builder, xa, _VD), _vload(builder, xyz.data, b, _VD))
        dy = builder.fsub(_splat(builder, ya, _VD),
                          _vload(builder, xyz.data, builder.add(m, b), _VD))
        dz = builder.fsub(_splat(builder, za, _VD),
                          _vload(builder, xyz.data, builder.add(builder.add(m, m), b), _VD))
        d2 = builder.fadd(builder.fadd(builder.fmul(dx, dx), builder.fmul(dy, dy)),
                          builder.fmul(dz, dz))
        if radii:
            sr = _data(context, builder, signature.args[1], asr)
            reach = builder.fadd(builder.fadd(_splat(builder, ra, _VD),
                                              _vload(builder, sr.data, b, _VD)),
                                 _splat(builder, extra, _VD))
            lim = builder.fmul(reach, reach)
        else:
            lim = _splat(builder, rr, _VD)
        hit = builder.fcmp_ordered('<', d2, lim)
        slot = builder.add(_splat(builder, b, _VL), ir.Constant(_VL, list(range(LANES))))
        inside = builder.icmp_unsigned('<', slot, _splat(builder, hi, _VL))
        return builder.bitcast(builder.and_(hit, inside), _MASK)
    return codegen


def _is_array(t, ndim, dtypes):
    return (isinstance(t, types.Array) and t.ndim == ndim and t.layout == 'C'
            and t.dtype in dtypes)


def _check(ints=(), floats=(), arrays=()):
    if not all(t == types.uint64 for t in ints):
        raise TypeError('slots and positions must be uint64')
    if not all(t == types.float64 for t in floats):
        raise TypeError('coordinates and limits must be float64')
    for t, ndim, dtypes in arrays:
        if not _is_array(t, ndim, dtypes):
            raise TypeError(f'expected a C-contiguous {ndim}-d array of {dtypes}, got {t}')


@intrinsic
def hit_mask(typingctx, xyz, b, xa, ya, za, rr, hi):
    """Equal radii: bit l set for slot s = b + l when s < hi and |p_a - p_s|^2 < rr [m^2].

    xyz: (3, m) sorted x, y, z rows [m], readable to b + LANES - 1; b, hi uint64. Returns
    the mask (an unsigned LANES-bit integer)."""
    _check((b, hi), (xa, ya, za, rr), [(xyz, 2, (types.float64,))])
    return types.uint8(xyz, b, xa, ya, za, rr, hi), _mask_codegen(False)


@intrinsic
def hit_mask_radii(typingctx, xyz, sr, b, xa, ya, za, ra, extra, hi):
    """As hit_mask, each candidate with its own limit ((ra + sr[s]) + extra)^2 [m^2]."""
    _check((b, hi), (xa, ya, za, ra, extra),
           [(xyz, 2, (types.float64,)), (sr, 1, (types.float64,))])
    return types.uint8(xyz, sr, b, xa, ya, za, ra, extra, hi), _mask_codegen(True)


@intrinsic
def popcount(typingctx, mask):
    """The set bits of a hit mask, as uint64."""
    if mask != types.uint8:
        raise TypeError('mask must be uint8')

    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_MASK, [_MASK]),
                                            f'llvm.ctpop.i{LANES}')
        return builder.zext(builder.call(fn, [args[0]]), _I64)
    return types.uint64(mask), codegen


def _compress(builder, values, ptr, mask):
    vty = values.type
    fn = cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(ir.VoidType(), [vty, vty.element.as_pointer(), _VB]),
        f'llvm.masked.compressstore.v{LANES}i{vty.element.width}')
    builder.call(fn, [values, ptr, builder.bitcast(mask, _VB)])


@intrinsic
def store_pairs(typingctx, sidx, b, mask, ia, out_i, out_j, q):
    """For each set bit l of mask, in order: (min(ia, sidx[b + l]), max(...)) to out_i[q],
    out_j[q], q advancing. sidx int64, readable to b + LANES - 1; out_i, out_j int64 (or
    int32: truncated)."""
    ints = (types.int32, types.int64)
    _check((b, q), (), [(sidx, 1, (types.int64,)), (out_i, 1, ints), (out_j, 1, ints)])
    if mask != types.uint8 or ia != types.int64:
        raise TypeError('mask must be uint8 and ia int64')

    def codegen(context, builder, signature, args):
        asidx, vb, vmask, via, aoi, aoj, vq = args
        s = _data(context, builder, signature.args[0], asidx)
        j = _vload(builder, s.data, vb, _VL)
        i = _splat(builder, via, _VL)
        lower = builder.icmp_signed('<', j, i)
        for k, (arg, lo, hi) in enumerate(((aoi, j, i), (aoj, i, j))):
            aty = signature.args[4 + k]
            o = _data(context, builder, aty, arg)
            v = builder.select(lower, lo, hi)
            if aty.dtype == types.int32:
                v = builder.trunc(v, _VI)
            _compress(builder, v, builder.gep(o.data, [vq]), vmask)
        return context.get_dummy_value()
    return types.none(sidx, b, mask, ia, out_i, out_j, q), codegen


@intrinsic
def store_partners(typingctx, sidx, b, mask, out, q):
    """For each set bit l of mask, in order: sidx[b + l] to out[q], q advancing (out int32
    or int64: truncated to it)."""
    _check((b, q), (), [(sidx, 1, (types.int64,)), (out, 1, (types.int32, types.int64))])
    if mask != types.uint8:
        raise TypeError('mask must be uint8')

    def codegen(context, builder, signature, args):
        asidx, vb, vmask, aout, vq = args
        s = _data(context, builder, signature.args[0], asidx)
        j = _vload(builder, s.data, vb, _VL)
        o = _data(context, builder, signature.args[3], aout)
        if signature.args[3].dtype == types.int32:
            j = builder.trunc(j, _VI)
        _compress(builder, j, builder.gep(o.data, [vq]), vmask)
        return context.get_dummy_value()
    return types.none(sidx, b, mask, out, q), codegen


__all__ = ['LANES', 'hit_mask', 'hit_mask_radii', 'popcount', 'store_pairs', 'store_partners']
