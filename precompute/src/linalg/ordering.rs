//! Fill-reducing orderings for the sparse Cholesky factorisation of kernel-DOF matrices.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::SymbolicSparseColMatRef;

/// Block sizes tried by [`block_ordering`]: the DOFs of one quadratic kernel (30), one linear
/// kernel (12), one node (3).
const ORDERING_BLOCKS: [usize; 3] = [30, 12, 3];

/// A fill-reducing ordering computed on the block graph when the pattern consists of dense
/// B×B blocks (as kernel-DOF matrices do): AMD on n/B nodes instead of n, expanded so each
/// block stays contiguous. That is both much cheaper to compute and gives the supernodal
/// factorisation whole blocks.
///
/// `indptr`, `indices`: the CSR (equivalently, for a symmetric pattern, CSC) arrays of an n × n
/// pattern with sorted, unique column indices per row. Returns (forward, inverse) permutations
/// of `0..n` (`forward[new] = old`, `inverse[old] = new`), or `None` when no block structure is
/// found (then plain AMD is the caller's choice).
pub fn block_ordering(
    indptr: &[usize],
    indices: &[usize],
    n: usize,
) -> Option<(Vec<usize>, Vec<usize>)> {
    let b = ORDERING_BLOCKS
        .into_iter()
        .find(|&b| n.is_multiple_of(b) && n > b && has_block_pattern(indptr, indices, n, b))?;
    let nb = n / b;
    let mut bptr = Vec::with_capacity(nb + 1);
    let mut bidx = Vec::new();
    bptr.push(0);
    for p in 0..nb {
        let row = &indices[indptr[p * b]..indptr[p * b + 1]];
        bidx.extend(row.iter().step_by(b).map(|&c| c / b));
        bptr.push(bidx.len());
    }
    let graph = SymbolicSparseColMatRef::new_checked(nb, nb, &bptr, None, &bidx);
    let mut fwd = vec![0usize; nb];
    let mut inv = vec![0usize; nb];
    let mut mem = MemBuffer::try_new(faer::sparse::linalg::amd::order_scratch::<usize>(
        nb,
        bidx.len(),
    ))
    .ok()?;
    faer::sparse::linalg::amd::order(
        &mut fwd,
        &mut inv,
        graph,
        Default::default(),
        MemStack::new(&mut mem),
    )
    .ok()?;
    let forward: Vec<usize> = fwd.iter().flat_map(|&p| p * b..(p + 1) * b).collect();
    let mut inverse = vec![0usize; n];
    for (new, &old) in forward.iter().enumerate() {
        inverse[old] = new;
    }
    Some((forward, inverse))
}

/// True when rows come in groups of `b` with identical column lists made of whole blocks.
fn has_block_pattern(indptr: &[usize], indices: &[usize], n: usize, b: usize) -> bool {
    (0..n / b).all(|p| {
        let first = &indices[indptr[p * b]..indptr[p * b + 1]];
        first.len().is_multiple_of(b)
            && first
                .chunks_exact(b)
                .all(|c| c[0] % b == 0 && c.windows(2).all(|w| w[1] == w[0] + 1))
            && (1..b).all(|r| &indices[indptr[p * b + r]..indptr[p * b + r + 1]] == first)
    })
}
