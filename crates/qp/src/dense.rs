//! Small dense solves without heap allocation: faer's in-place LU on caller buffers.

use core::mem::MaybeUninit;

use faer::dyn_stack::MemStack;
use faer::linalg::lu::partial_pivoting::{factor::lu_in_place, solve::solve_in_place};
use faer::{MatMut, MatRef, Par};

/// Systems up to this dimension are solved in stack buffers; larger ones use the heap.
pub(crate) const STACK_DIM: usize = 40;

/// Runs `f` on a zeroed scratch slice of `len` entries, on the stack when it fits. Small systems
/// (a filter's KKT system is 3 to 10 wide) get a small buffer: zeroing the largest one for every
/// solve had cost more than the solve.
pub(crate) fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f64]) -> R) -> R {
    const SMALL: usize = 2 * 12 * 12;
    if len <= SMALL {
        let mut buf = [0.0; SMALL];
        f(&mut buf[..len])
    } else if len <= STACK_DIM * STACK_DIM {
        let mut buf = [0.0; STACK_DIM * STACK_DIM];
        f(&mut buf[..len])
    } else {
        f(&mut vec![0.0; len])
    }
}

/// Solves `a x = b` for the column-major `d x d` matrix `a`, in place: `a` is overwritten by its
/// LU factors and `b` by `x`. Returns `false` when the result is not finite.
pub(crate) fn lu_solve(a: &mut [f64], d: usize, b: &mut [f64]) -> bool {
    let mut perm_stack = [0usize; 2 * STACK_DIM];
    let mut perm_heap = Vec::new();
    let perms: &mut [usize] = if d <= STACK_DIM {
        &mut perm_stack[..2 * d]
    } else {
        perm_heap.resize(2 * d, 0);
        &mut perm_heap
    };
    let (fwd, bwd) = perms.split_at_mut(d);
    // Row permutations need `d` indices of scratch at most.
    let mut bytes = [MaybeUninit::<u8>::uninit(); 8 * STACK_DIM + 256];
    let mut heap_bytes = Vec::new();
    let raw: &mut [MaybeUninit<u8>] = if d <= STACK_DIM {
        &mut bytes
    } else {
        heap_bytes.resize(8 * d + 256, MaybeUninit::uninit());
        &mut heap_bytes
    };
    let stack = MemStack::new(raw);
    let (_, perm) = lu_in_place(
        MatMut::from_column_major_slice_mut(a, d, d),
        fwd,
        bwd,
        Par::Seq,
        stack,
        Default::default(),
    );
    let lu = MatRef::from_column_major_slice(a, d, d);
    solve_in_place(
        lu,
        lu,
        perm,
        MatMut::from_column_major_slice_mut(b, d, 1),
        Par::Seq,
        stack,
    );
    b.iter().all(|v| v.is_finite())
}
