//! A dense Cholesky factorisation and forward substitution that round
//! exactly as nalgebra's (`Cholesky::new`, `solve_lower_triangular`), so a
//! caller can switch to it without changing an answer's bits, but over one
//! reused buffer and with the sums of several rows kept in registers.
//!
//! The batch fit's restricted likelihood (`batch::likelihood_shadowing_structure`)
//! factors a correlation matrix of up to 72 samples at each of 160 candidate
//! structures per solve; there nalgebra's factorisation and solves (a call
//! to `axpy` per column pair, a copy of the factor, an allocation per
//! solve) took about a quarter of a 33-sample batch solve
//! (docs/PERFORMANCE.md).
//!
//! nalgebra's factorisation is left-looking by columns: entry `(i, j)`,
//! `i ≥ j`, starts at `A_ij`, has `L_jk·L_ik` subtracted for `k = 0, 1, …,
//! j − 1` in that order (each product rounded, then the difference), and is
//! then divided by `L_jj = √(A_jj − …)`; a pivot that is not positive (zero,
//! negative or NaN) fails it. This module does the same operations in the
//! same order; only which rows are summed side by side differs, and rows do
//! not interact.

/// Rows of one column whose sums run side by side (independent chains the
/// compiler packs into vector registers).
const BLOCK_ROWS: usize = 8;

/// The lower Cholesky factor `L` (`A = L·Lᵀ`) of a symmetric matrix, in a
/// buffer reused between factorisations: column-major, each column padded
/// with [`BLOCK_ROWS`] zero rows so that every column's rows from the
/// diagonal down run in whole blocks. Entries above the diagonal are not
/// kept (`into_matrix` gives them as zeros).
#[derive(Debug, Clone, Default)]
pub struct LowerCholesky {
    order: usize,
    data: Vec<f64>,
}

impl LowerCholesky {
    /// An empty factor; [`LowerCholesky::factor`] fills it.
    pub fn new() -> Self {
        Self::default()
    }

    /// Distance between columns in the buffer.
    fn stride(&self) -> usize {
        self.order + BLOCK_ROWS
    }

    /// Factors the symmetric `order × order` matrix whose lower triangle is
    /// `lower(i, j)` (called once for each `i ≥ j`, column by column).
    /// `false` where a pivot is not positive, as nalgebra's `Cholesky::new`
    /// gives `None`; the buffer then holds a partial factor and must not be
    /// used.
    pub fn factor(&mut self, order: usize, mut lower: impl FnMut(usize, usize) -> f64) -> bool {
        self.order = order;
        let stride = self.stride();
        // Entries above the diagonal are never read: no need to clear them.
        self.data.resize(stride * order, 0.0);
        for (j, column) in self.data.chunks_exact_mut(stride).enumerate() {
            for (i, entry) in column.iter_mut().enumerate().take(order).skip(j) {
                *entry = lower(i, j);
            }
            column[order..].fill(0.0);
        }
        self.factor_in_place()
    }

    fn factor_in_place(&mut self) -> bool {
        let (n, stride) = (self.order, self.stride());
        for j in 0..n {
            let (done, rest) = self.data.split_at_mut(j * stride);
            // Rows j.. of column j in whole blocks; the last one reaches
            // into the zero padding (at most `BLOCK_ROWS − 1` rows), whose
            // sums stay zero and are never read as a real row.
            let blocks = (n - j).div_ceil(BLOCK_ROWS);
            let column = &mut rest[j..j + blocks * BLOCK_ROWS];
            for (b, block) in column.chunks_exact_mut(BLOCK_ROWS).enumerate() {
                let first_row = j + b * BLOCK_ROWS;
                let mut sums = [0.0; BLOCK_ROWS];
                sums.copy_from_slice(block);
                for column_k in done.chunks_exact(stride) {
                    let l_jk = column_k[j];
                    let rows = &column_k[first_row..first_row + BLOCK_ROWS];
                    for (sum, l_ik) in sums.iter_mut().zip(rows) {
                        *sum -= l_jk * l_ik;
                    }
                }
                block.copy_from_slice(&sums);
            }
            let pivot = column[0];
            // nalgebra: zero fails, and so does what `try_sqrt` refuses
            // (a negative or NaN pivot): only a positive one goes on.
            if pivot.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                return false;
            }
            let root = pivot.sqrt();
            column[0] = root;
            for entry in &mut column[1..n - j] {
                *entry /= root;
            }
        }
        true
    }

    /// `L_ij`, `i ≥ j`.
    pub fn entry(&self, i: usize, j: usize) -> f64 {
        self.data[i + j * self.stride()]
    }

    /// `ln det A = 2·Σ ln L_ii`, the diagonal summed in order.
    pub fn log_determinant(&self) -> f64 {
        2.0 * (0..self.order).map(|i| self.entry(i, i).ln()).sum::<f64>()
    }

    /// Overwrites each column of `columns` (column-major, `order` rows
    /// each) with `L⁻¹` times it, as nalgebra's `solve_lower_triangular`.
    /// `false` where a diagonal entry is zero.
    pub fn solve_lower_in_place(&self, columns: &mut [f64]) -> bool {
        let (n, stride) = (self.order, self.stride());
        if n == 0 {
            return true;
        }
        for column in columns.chunks_exact_mut(n) {
            for i in 0..n {
                let l_i = &self.data[i * stride..i * stride + n];
                let diagonal = l_i[i];
                if diagonal == 0.0 {
                    return false;
                }
                let coefficient = column[i] / diagonal;
                column[i] = coefficient;
                for (entry, l_ri) in column[i + 1..].iter_mut().zip(&l_i[i + 1..]) {
                    *entry -= coefficient * l_ri;
                }
            }
        }
        true
    }

    /// The factor as an nalgebra matrix (zeros above the diagonal), as
    /// `Cholesky::unpack` gives it.
    pub fn into_matrix(self) -> nalgebra::DMatrix<f64> {
        nalgebra::DMatrix::from_fn(self.order, self.order, |i, j| {
            if i >= j { self.entry(i, j) } else { 0.0 }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SeededRng;
    use nalgebra::DMatrix;

    /// A random symmetric matrix: `B·Bᵀ/n + shift·I` (positive definite
    /// for a positive shift, possibly not for a negative one).
    fn symmetric(rng: &mut SeededRng, n: usize, shift: f64) -> DMatrix<f64> {
        let b = DMatrix::from_fn(n, n, |_, _| rng.normal(0.0, 1.0));
        &b * b.transpose() / n as f64 + DMatrix::identity(n, n) * shift
    }

    /// The batch fit's use: `(1 − τ)·exp(−d_ij/L)` off the diagonal, 1 on
    /// it, over random points with repeats (co-located samples).
    fn correlation(rng: &mut SeededRng, n: usize, tau: f64, decorrelation_m: f64) -> DMatrix<f64> {
        let mut points: Vec<(f64, f64)> = Vec::new();
        for _ in 0..n {
            if !points.is_empty() && rng.uniform() < 0.2 {
                let k = (rng.uniform() * points.len() as f64) as usize % points.len();
                points.push(points[k]);
            } else {
                points.push((rng.uniform_in(0.0, 300.0), rng.uniform_in(0.0, 300.0)));
            }
        }
        DMatrix::from_fn(n, n, |i, j| {
            if i == j {
                return 1.0;
            }
            let d =
                ((points[i].0 - points[j].0).powi(2) + (points[i].1 - points[j].1).powi(2)).sqrt();
            (-d / decorrelation_m).exp() * (1.0 - tau)
        })
    }

    fn bits(m: &DMatrix<f64>) -> Vec<u64> {
        m.iter().map(|v| v.to_bits()).collect()
    }

    /// Factor, log-determinant and solves against nalgebra's, bit for bit,
    /// and the same failures.
    fn check_against_nalgebra(
        ours: &mut LowerCholesky,
        a: &DMatrix<f64>,
        rhs: &DMatrix<f64>,
    ) -> bool {
        let n = a.nrows();
        let ok = ours.factor(n, |i, j| a[(i, j)]);
        let theirs = a.clone().cholesky();
        assert_eq!(ok, theirs.is_some(), "the same failure, order {n}");
        let Some(theirs) = theirs else {
            return false;
        };
        let l = theirs.unpack();
        let their_log_det = 2.0 * l.diagonal().iter().map(|v| v.ln()).sum::<f64>();
        assert_eq!(ours.log_determinant().to_bits(), their_log_det.to_bits());
        let mut solved = rhs.as_slice().to_vec();
        assert!(ours.solve_lower_in_place(&mut solved));
        let their_solved = l.solve_lower_triangular(rhs).expect("a positive diagonal");
        assert_eq!(
            solved.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            bits(&their_solved),
            "solve, order {n}"
        );
        assert_eq!(
            bits(&ours.clone().into_matrix()),
            bits(&l),
            "factor, order {n}"
        );
        true
    }

    #[test]
    fn the_factor_and_the_solves_are_nalgebras_bit_for_bit() {
        let mut rng = SeededRng::from_seed(20261218);
        let (mut factored, mut failed) = (0, 0);
        // One buffer for all, sizes up and down: nothing of an earlier
        // factor may leak into a later one.
        let mut ours = LowerCholesky::new();
        for n in (1..=40).chain([47, 64, 72, 81, 100, 9, 2, 1, 33]) {
            for trial in 0..6 {
                let a = match trial {
                    0 => symmetric(&mut rng, n, 1e-3),
                    1 => symmetric(&mut rng, n, -0.05),
                    2 => correlation(&mut rng, n, 0.1, 60.0),
                    3 => correlation(&mut rng, n, 0.0, 400.0),
                    4 => correlation(&mut rng, n, 0.9, 5.0),
                    _ => correlation(&mut rng, n, 1e-12, 1000.0),
                };
                let rhs = DMatrix::from_fn(n, 4, |_, _| rng.normal(0.0, 10.0));
                if check_against_nalgebra(&mut ours, &a, &rhs) {
                    factored += 1;
                } else {
                    failed += 1;
                }
            }
        }
        // Both branches were exercised.
        assert!(
            factored > 150 && failed > 10,
            "{factored} factored, {failed} failed"
        );
    }

    #[test]
    fn pivots_that_are_not_positive_fail() {
        let mut ours = LowerCholesky::new();
        for bad in [0.0, -0.0, -1.0, f64::NAN] {
            let a = DMatrix::from_fn(2, 2, |i, j| match (i, j) {
                (1, 1) => bad,
                (0, 0) => 1.0,
                _ => 0.0,
            });
            assert!(!ours.factor(2, |i, j| a[(i, j)]), "pivot {bad}");
            assert!(a.cholesky().is_none(), "nalgebra refuses pivot {bad} too");
        }
        assert!(ours.factor(0, |_, _| f64::NAN));
        assert_eq!(ours.log_determinant(), 0.0);
        assert!(ours.solve_lower_in_place(&mut []));
    }
}
