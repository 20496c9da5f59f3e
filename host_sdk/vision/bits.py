"""Bit-counting intrinsics for the compiled kernels (LLVM's cttz, ctlz, ctpop: one instruction each on x86-64)."""

from __future__ import annotations

from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

__all__ = ["ctz", "clz", "popcount"]


@intrinsic
def ctz(typingctx, x):
    """Index of the lowest set bit of an int64 (64 for 0)."""
    def codegen(context, builder, sig, args):
        return builder.cttz(args[0], ir.Constant(ir.IntType(1), 0))
    return types.int64(types.int64), codegen


@intrinsic
def popcount(typingctx, x):
    """Number of set bits of an int64."""
    def codegen(context, builder, sig, args):
        return builder.ctpop(args[0])
    return types.int64(types.int64), codegen


@intrinsic
def clz(typingctx, x):
    """Number of zero bits above the highest set bit of an int64 (64 for 0)."""
    def codegen(context, builder, sig, args):
        return builder.ctlz(args[0], ir.Constant(ir.IntType(1), 0))
    return types.int64(types.int64), codegen
