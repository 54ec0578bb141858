//! The sparse tangent `∇²U` on the block pattern of K and the third derivative of U contracted
//! with two directions (module docs of [`super`]).

use nalgebra::DMatrix;
use pienerf_runtime::math::sparse::CsrMatrix;
use pienerf_runtime::sim::material::{self, Hessian36, Vector36};
use rayon::prelude::*;

use super::{NonlinearModel, TOUCHED, V_INDEX};

impl NonlinearModel<'_> {
    /// The sparse tangent `∇²U(q)` (full symmetric CSR, the block pattern of K), N/m.
    pub fn tangent(&self, q: &[f64]) -> CsrMatrix {
        let mut t = self.pattern.clone();
        self.tangent_into(q, &mut t.data);
        t
    }

    /// Writes the values of `∇²U(q)` into `data` (the pattern's order; overwritten). The
    /// per-IP 36×36 Hessians are computed once (10 KiB per IP), then each kernel's row block.
    pub(super) fn tangent_into(&self, q: &[f64], data: &mut [f64]) {
        let hessians: Vec<Hessian36> = (0..self.ips.len())
            .into_par_iter()
            .map(|k| {
                let (v, _) = Self::kinematics(&self.jacobian(k), q);
                let (f, d) = material::unpack(v.as_slice());
                material::hessian(self.model, &self.point(k), &f, &d)
            })
            .collect();
        let block = 3 * self.slots;
        let indptr = &self.pattern.indptr;
        let mut chunks = Vec::with_capacity(self.n_kernels);
        let mut rest = data;
        for i in 0..self.n_kernels {
            let len = indptr[(i + 1) * block] - indptr[i * block];
            let (head, tail) = rest.split_at_mut(len);
            chunks.push(head);
            rest = tail;
        }
        chunks
            .into_par_iter()
            .enumerate()
            .for_each(|(i, chunk)| self.tangent_rows(&hessians, i, chunk));
    }

    /// Kernel i's 3S tangent rows (`chunk`: row-major, each row `nbrs·3S` wide).
    fn tangent_rows(&self, hessians: &[Hessian36], i: usize, chunk: &mut [f64]) {
        let s = self.slots;
        let block = 3 * s;
        chunk.fill(0.0);
        let row0 = self.pattern.indptr[i * block];
        let width = self.pattern.indptr[i * block + 1] - row0;
        let nbrs: Vec<usize> = self.pattern.indices[row0..row0 + width]
            .iter()
            .step_by(block)
            .map(|&c| c / block)
            .collect();
        for &(k, local) in &self.by_kernel[i] {
            let jac = self.jacobian(k);
            let h = &hessians[k];
            // Column offset within the row of every local slot γ.
            let cols: Vec<usize> = jac
                .dof
                .iter()
                .map(|&dof| {
                    let kernel = dof / block;
                    let slot = (dof % block) / 3;
                    nbrs.binary_search(&kernel).expect("kernel pair in pattern") * block + 3 * slot
                })
                .collect();
            // G_d = J_iᵀ H restricted to the columns V_INDEX[d][·] (3S × 12), then the rows are
            // G_d B (B: 12 × local slots, the chain coefficients), one small GEMM per d.
            let n_local = jac.coef.len();
            let b = DMatrix::from_fn(TOUCHED, n_local, |t, g| jac.coef[g][t]);
            let mut g_d = [(); 3].map(|_| DMatrix::<f64>::zeros(block, TOUCHED));
            for a in 0..s {
                let cb = &jac.coef[local * s + a];
                for c in 0..3 {
                    let mut w = [0.0; 36];
                    for (t, &bt) in cb.iter().enumerate() {
                        for (wv, hv) in w.iter_mut().zip(h.column(V_INDEX[c][t]).iter()) {
                            *wv += bt * hv;
                        }
                    }
                    for (d, g) in g_d.iter_mut().enumerate() {
                        for t in 0..TOUCHED {
                            g[(3 * a + c, t)] = w[V_INDEX[d][t]];
                        }
                    }
                }
            }
            for (d, g) in g_d.iter().enumerate() {
                let rows = g * &b;
                for r in 0..block {
                    let out = &mut chunk[r * width..(r + 1) * width];
                    for (gamma, &col) in cols.iter().enumerate() {
                        out[col + d] += rows[(r, gamma)];
                    }
                }
            }
            for a in 0..s {
                let pin = self.pin[k] * jac.value[local * s + a];
                if pin == 0.0 {
                    continue;
                }
                for c in 0..3 {
                    let out = &mut chunk[(3 * a + c) * width..(3 * a + c + 1) * width];
                    for (&col, &ng) in cols.iter().zip(&jac.value) {
                        out[col + c] += pin * ng;
                    }
                }
            }
        }
    }

    /// `(∂(∇²U)/∂q · x) y` at q (N/m² · m²): the third derivative of U contracted with x and y,
    /// symmetric in x and y. Per IP, `J_kᵀ [H_k(v + εa) − H_k(v − εa)] b / 2ε` with `a = J_k x`,
    /// `b = J_k y` and ε chosen so that the largest strain-like entry of εa (|a_F|, `h_l |a_D_l|`)
    /// is `strain_step` (default [`DERIVATIVE_STRAIN_STEP`](super::DERIVATIVE_STRAIN_STEP)).
    /// The pin penalty is quadratic and contributes nothing.
    pub fn tangent_derivative(
        &self,
        q: &[f64],
        x: &[f64],
        y: &[f64],
        strain_step: f64,
    ) -> Vec<f64> {
        let per_ip: Vec<(Vector36, [f64; 3])> = (0..self.ips.len())
            .into_par_iter()
            .map(|k| {
                let jac = self.jacobian(k);
                let (v, _) = Self::kinematics(&jac, q);
                let (mut a, _) = Self::kinematics(&jac, x);
                let (mut b, _) = Self::kinematics(&jac, y);
                for c in 0..3 {
                    a[4 * c] -= 1.0;
                    b[4 * c] -= 1.0;
                }
                let h = self.ips.extent[k];
                let size = (0..36)
                    .map(|i| {
                        if i < 9 {
                            a[i].abs()
                        } else {
                            h[(i - 9) / 9] * a[i].abs()
                        }
                    })
                    .fold(0.0, f64::max);
                if size == 0.0 {
                    return (Vector36::zeros(), [0.0; 3]);
                }
                let eps = strain_step / size;
                let p = self.point(k);
                let at = |sign: f64| {
                    let w = v + a * (sign * eps);
                    let (f, d) = material::unpack(w.as_slice());
                    material::hessian(self.model, &p, &f, &d) * b
                };
                ((at(1.0) - at(-1.0)) / (2.0 * eps), [0.0; 3])
            })
            .collect();
        self.gather(&per_ip)
    }
}
