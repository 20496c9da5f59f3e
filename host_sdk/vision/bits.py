"""LLVM intrinsics for the compiled kernels: bit counts (cttz, ctlz, ctpop), prefetch, unaligned 8-byte load."""

from __future__ import annotations

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

__all__ = ["ctz", "clz", "popcount", "prefetch", "load8"]


_NOT_UNDEF = ir.Constant(ir.IntType(1), 0)  # a zero input is defined: the count is 64


def _count(name: str, build, doc: str):
    """An int64 -> int64 intrinsic that is one LLVM instruction, build(builder, x)."""
    def typer(typingctx, x):
        def codegen(context, builder, sig, args):
            return build(builder, args[0])
        return types.int64(types.int64), codegen
    typer.__name__ = typer.__qualname__ = name
    typer.__doc__ = doc
    return intrinsic(typer)


ctz = _count("ctz", lambda b, x: b.cttz(x, _NOT_UNDEF), "Index of the lowest set bit of an int64 (64 for 0).")
clz = _count("clz", lambda b, x: b.ctlz(x, _NOT_UNDEF), "Zero bits above the highest set bit of an int64 (64 for 0).")
popcount = _count("popcount", lambda b, x: b.ctpop(x), "Number of set bits of an int64.")


@intrinsic
def prefetch(typingctx, arr, offset):
    """Asks for the cache line holding element offset of a C-contiguous array (no load, no wait)."""
    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        i8p = ir.IntType(8).as_pointer()
        ptr = builder.bitcast(builder.gep(ary.data, [args[1]]), i8p)
        i32 = ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                                            "llvm.prefetch.p0i8")
        builder.call(fn, [ptr, ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])  # read, keep, data
        return context.get_dummy_value()
    return types.void(arr, types.int64), codegen


@intrinsic
def load8(typingctx, arr, offset):
    """The 8 bytes of a C-contiguous uint8 array from element offset, as a little-endian uint64 (any alignment)."""
    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        ptr = builder.bitcast(builder.gep(ary.data, [args[1]]), ir.IntType(64).as_pointer())
        return builder.load(ptr, align=1)
    return types.uint64(arr, types.int64), codegen
