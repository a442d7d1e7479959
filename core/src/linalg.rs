//! Small dense linear-algebra helpers on top of nalgebra.
//!
//! nalgebra's iterative decompositions (Schur, symmetric eigen, SVD) loop until convergence by
//! default, and some inputs never converge: the closed loop of `[linear] a = −I₈` with
//! `b` a column of ones (eight eigenvalues at −1 up to rounding) kept `is_hurwitz` spinning for
//! minutes. Every decomposition here is therefore bounded ([`iteration_bound`]) and, where the
//! bound is reached, answered by a method that always terminates: the Lyapunov test for
//! Hurwitz, bisection on it for the spectral abscissa, cyclic Jacobi for symmetric
//! eigenvalues, QR then one-sided Jacobi for the SVD. Where nalgebra converges, its result is
//! used unchanged (the same tolerances as its unbounded calls), so every run that finished
//! before gives the same bits.

use nalgebra::{DMatrix, DVector, Dyn, Schur, SymmetricEigen, SVD};

/// Most iterations allowed to a QR-type decomposition of an n × n (or n-column) problem:
/// LAPACK's Hessenberg QR allows 30 per eigenvalue, at least 300 (`dhseqr`'s
/// `ITMAX = 30·max(10, n)`).
pub fn iteration_bound(n: usize) -> usize {
    30 * n.max(10)
}

/// Most sweeps of the Jacobi fallbacks (they converge quadratically, in under 15 sweeps for
/// the sizes kairos handles).
pub const JACOBI_SWEEPS: usize = 60;

fn finite(a: &DMatrix<f64>) -> bool {
    a.iter().all(|v| v.is_finite())
}

/// Largest real part of the eigenvalues of a square matrix (NaN for a non-finite one).
pub fn spectral_abscissa(a: &DMatrix<f64>) -> f64 {
    if a.nrows() == 0 {
        return f64::NEG_INFINITY;
    }
    if !finite(a) {
        return f64::NAN;
    }
    match Schur::try_new(a.clone(), f64::EPSILON, iteration_bound(a.nrows())) {
        Some(s) => s
            .complex_eigenvalues()
            .iter()
            .map(|z| z.re)
            .fold(f64::NEG_INFINITY, f64::max),
        None => abscissa_by_bisection(a),
    }
}

/// The spectral abscissa as the least α for which A − αI is Hurwitz (by the Lyapunov test),
/// bisected in the Gershgorin bound [−‖A‖∞ − 1, ‖A‖∞ + 1] to 1e-10·max(1, ‖A‖∞).
fn abscissa_by_bisection(a: &DMatrix<f64>) -> f64 {
    let n = a.nrows();
    let r = a
        .row_iter()
        .map(|row| row.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    let eye = DMatrix::<f64>::identity(n, n);
    let (mut lo, mut hi) = (-r - 1.0, r + 1.0);
    while hi - lo > 1e-10 * r.max(1.0) {
        let mid = 0.5 * (lo + hi);
        if hurwitz_by_lyapunov(&(a - &eye * mid)) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Lyapunov's test: A is Hurwitz iff AᵀP + PA = −I has a positive definite solution.
fn hurwitz_by_lyapunov(a: &DMatrix<f64>) -> bool {
    let n = a.nrows();
    lyapunov(a, &DMatrix::identity(n, n)).is_some_and(|p| finite(&p) && p.cholesky().is_some())
}

/// All eigenvalues in the open left half plane (false for a non-finite matrix).
pub fn is_hurwitz(a: &DMatrix<f64>) -> bool {
    if a.nrows() == 0 || !finite(a) {
        return a.nrows() == 0;
    }
    match Schur::try_new(a.clone(), f64::EPSILON, iteration_bound(a.nrows())) {
        Some(s) => s.complex_eigenvalues().iter().all(|z| z.re < 0.0),
        None => hurwitz_by_lyapunov(a),
    }
}

/// The eigenvalues of a symmetric matrix (its lower triangle is read), in no particular
/// order; NaN for a non-finite matrix.
pub fn symmetric_eigenvalues(a: &DMatrix<f64>) -> DVector<f64> {
    let n = a.nrows();
    if !finite(a) {
        return DVector::from_element(n, f64::NAN);
    }
    if n == 0 {
        return DVector::zeros(0);
    }
    match SymmetricEigen::try_new(a.clone(), f64::EPSILON, iteration_bound(n)) {
        Some(e) => e.eigenvalues,
        None => jacobi_eigenvalues(a),
    }
}

/// Cyclic Jacobi (Golub & Van Loan §8.5): rotations that zero each off-diagonal entry in turn
/// until the off-diagonal part is below ε‖A‖_F.
fn jacobi_eigenvalues(a: &DMatrix<f64>) -> DVector<f64> {
    let n = a.nrows();
    let mut m = DMatrix::from_fn(n, n, |i, j| if i >= j { a[(i, j)] } else { a[(j, i)] });
    let tol = f64::EPSILON * m.norm();
    for _ in 0..JACOBI_SWEEPS {
        let off = (m.norm_squared() - m.diagonal().norm_squared()).max(0.0).sqrt();
        if off <= tol {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                if m[(p, q)] == 0.0 {
                    continue;
                }
                let theta = (m[(q, q)] - m[(p, p)]) / (2.0 * m[(p, q)]);
                let t = theta.signum() / (theta.abs() + theta.hypot(1.0));
                let c = 1.0 / t.hypot(1.0);
                // M ← JᵀMJ: the columns, then the rows.
                rotate_columns(&mut m, p, q, c, t * c);
                rotate_rows(&mut m, p, q, c, t * c);
            }
        }
    }
    m.diagonal()
}

/// Columns p, q of `m` ← (c·m_p − s·m_q, s·m_p + c·m_q).
fn rotate_columns(m: &mut DMatrix<f64>, p: usize, q: usize, c: f64, s: f64) {
    for k in 0..m.nrows() {
        let (mp, mq) = (m[(k, p)], m[(k, q)]);
        m[(k, p)] = c * mp - s * mq;
        m[(k, q)] = s * mp + c * mq;
    }
}

/// Rows p, q of `m` ← (c·m_p − s·m_q, s·m_p + c·m_q).
fn rotate_rows(m: &mut DMatrix<f64>, p: usize, q: usize, c: f64, s: f64) {
    for k in 0..m.ncols() {
        let (mp, mq) = (m[(p, k)], m[(q, k)]);
        m[(p, k)] = c * mp - s * mq;
        m[(q, k)] = s * mp + c * mq;
    }
}

/// The SVD of `a` with U and Vᵀ, singular values in descending order (None for an empty or
/// non-finite matrix): nalgebra's, bounded; where it does not converge, QR then one-sided
/// Jacobi ([`jacobi_svd`]).
pub fn svd(a: DMatrix<f64>) -> Option<SVD<f64, Dyn, Dyn>> {
    if a.is_empty() || !finite(&a) {
        return None;
    }
    let k = a.nrows().min(a.ncols());
    SVD::try_new(a.clone(), true, true, f64::EPSILON * 5.0, iteration_bound(k)).or_else(|| Some(jacobi_svd(a)))
}

/// A = QR (Householder, direct), then R's columns orthogonalised by Jacobi rotations R J = UΣ
/// (Hestenes): A = (QU) Σ Jᵀ. A wide matrix is decomposed through its transpose.
fn jacobi_svd(a: DMatrix<f64>) -> SVD<f64, Dyn, Dyn> {
    if a.nrows() < a.ncols() {
        let t = jacobi_svd(a.transpose());
        return SVD {
            u: t.v_t.map(|v| v.transpose()),
            v_t: t.u.map(|u| u.transpose()),
            singular_values: t.singular_values,
        };
    }
    let qr = a.qr();
    let (q, mut x) = (qr.q(), qr.r());
    let k = x.ncols();
    let mut v = DMatrix::<f64>::identity(k, k);
    for _ in 0..JACOBI_SWEEPS {
        let mut rotated = false;
        for p in 0..k {
            for r in p + 1..k {
                let (alpha, beta) = (x.column(p).norm_squared(), x.column(r).norm_squared());
                let gamma = x.column(p).dot(&x.column(r));
                if gamma == 0.0 || gamma.abs() <= f64::EPSILON * (alpha * beta).sqrt() {
                    continue;
                }
                rotated = true;
                let zeta = (beta - alpha) / (2.0 * gamma);
                let t = zeta.signum() / (zeta.abs() + zeta.hypot(1.0));
                let c = 1.0 / t.hypot(1.0);
                rotate_columns(&mut x, p, r, c, t * c);
                rotate_columns(&mut v, p, r, c, t * c);
            }
        }
        if !rotated {
            break;
        }
    }
    let mut order: Vec<usize> = (0..k).collect();
    let sv: Vec<f64> = (0..k).map(|j| x.column(j).norm()).collect();
    order.sort_by(|&i, &j| sv[j].total_cmp(&sv[i]));
    let u_r = DMatrix::from_fn(k, k, |i, j| {
        let c = order[j];
        if sv[c] > 0.0 {
            x[(i, c)] / sv[c]
        } else {
            0.0
        }
    });
    SVD {
        u: Some(q * u_r),
        v_t: Some(DMatrix::from_fn(k, k, |i, j| v[(j, order[i])])),
        singular_values: DVector::from_iterator(k, order.iter().map(|&c| sv[c])),
    }
}

/// Symmetric and positive definite (Cholesky succeeds).
pub fn is_spd(a: &DMatrix<f64>) -> bool {
    a.is_square()
        && a.iter().all(|v| v.is_finite())
        && (a - a.transpose()).amax() <= 1e-12 * (1.0 + a.amax())
        && a.clone().cholesky().is_some()
}

/// Solve the continuous Lyapunov equation Aᵀ P + P A + Q = 0 by the Kronecker form
/// (an n² × n² LU: fine for the state sizes kairos handles, n ≤ 16). Returns None if singular.
pub fn lyapunov(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let at = a.transpose();
    let eye = DMatrix::<f64>::identity(n, n);
    // vec(AᵀP + PA) = (I ⊗ Aᵀ + Aᵀ ⊗ I) vec(P) for column-major vec.
    let k = eye.kronecker(&at) + at.kronecker(&eye);
    let rhs = -DMatrix::from_column_slice(n * n, 1, q.as_slice());
    let sol = k.lu().solve(&rhs)?;
    let p = DMatrix::from_column_slice(n, n, sol.as_slice());
    Some((&p + p.transpose()) * 0.5)
}

/// Largest singular value (the induced 2-norm); infinite for a matrix with a non-finite
/// entry.
pub fn norm2(a: &DMatrix<f64>) -> f64 {
    if a.is_empty() {
        return 0.0;
    }
    if !finite(a) {
        return f64::INFINITY;
    }
    let k = a.nrows().min(a.ncols());
    match SVD::try_new(a.clone(), false, false, f64::EPSILON * 5.0, iteration_bound(k)) {
        Some(s) => s.singular_values.iter().cloned().fold(0.0, f64::max),
        None => jacobi_svd(a.clone())
            .singular_values
            .iter()
            .cloned()
            .fold(0.0, f64::max),
    }
}

/// Euclidean norm of a slice.
pub fn vnorm(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// Relative distance ‖a − b‖/‖b‖ (of weight vectors: how far a is from the reference b).
pub fn rel_dist(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    d / vnorm(b)
}

/// The entries of `a` row by row.
pub fn row_major(a: &DMatrix<f64>) -> Vec<f64> {
    a.transpose().iter().cloned().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `f()` run on a thread: None if it has not returned within `secs` (a hang fails the
    /// test instead of hanging it).
    fn within<T: Send + 'static>(secs: u64, f: impl FnOnce() -> T + Send + 'static) -> Option<T> {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || tx.send(f()).ok());
        rx.recv_timeout(std::time::Duration::from_secs(secs)).ok()
    }

    fn jordan(n: usize, lambda: f64) -> DMatrix<f64> {
        DMatrix::from_fn(n, n, |i, j| match j {
            _ if j == i => lambda,
            _ if j == i + 1 => 1.0,
            _ => 0.0,
        })
    }

    fn diag(v: &[f64]) -> DMatrix<f64> {
        DMatrix::from_diagonal(&DVector::from_column_slice(v))
    }

    #[test]
    fn repeated_eigenvalues_are_classified_quickly() {
        // nalgebra's unbounded Schur iteration never returned on −I₁₆ − ½·11ᵀ (fifteen
        // eigenvalues at −1 up to rounding, one at −9).
        let clustered = -DMatrix::<f64>::identity(16, 16) - DMatrix::from_element(16, 16, 0.5);
        let cases = vec![
            (-DMatrix::<f64>::identity(8, 8), -1.0),
            (jordan(8, -1.0), -1.0),
            (jordan(4, 0.5), 0.5),
            (diag(&[-1.0, -1.0, 2.0, 2.0]), 2.0),
            (clustered, -1.0),
        ];
        for (a, want) in cases {
            let shown = format!("{a:.1}");
            let (h, s) = within(5, move || (is_hurwitz(&a), spectral_abscissa(&a)))
                .unwrap_or_else(|| panic!("no answer within 5 s for {shown}"));
            assert_eq!(h, want < 0.0, "Hurwitz of {shown}");
            // A Jordan block of 8 moves its eigenvalue by ε^(1/8) ≈ 1e-2 under rounding.
            assert!((s - want).abs() < 2e-2, "abscissa {s}, want {want}, of {shown}");
        }
    }

    #[test]
    fn the_fallbacks_agree_with_the_closed_forms() {
        for (a, want) in [
            (diag(&[-1.0, -1.0, 2.0, 2.0]), 2.0),
            (-DMatrix::<f64>::identity(8, 8), -1.0),
            (DMatrix::from_row_slice(2, 2, &[-0.5, 3.0, -3.0, -0.5]), -0.5),
            (jordan(3, -2.0), -2.0),
        ] {
            assert_eq!(hurwitz_by_lyapunov(&a), want < 0.0, "{a}");
            let s = abscissa_by_bisection(&a);
            assert!((s - want).abs() < 1e-4, "bisection {s}, want {want}: {a}");
        }
        // Jacobi eigenvalues: those of [[2, 1], [1, 2]] are 1 and 3; of 2·I₅ − 11ᵀ, 2 (four
        // times) and −3.
        let mut e: Vec<f64> = jacobi_eigenvalues(&DMatrix::from_row_slice(2, 2, &[2.0, 1.0, 1.0, 2.0]))
            .iter()
            .cloned()
            .collect();
        e.sort_by(f64::total_cmp);
        assert!((e[0] - 1.0).abs() < 1e-14 && (e[1] - 3.0).abs() < 1e-14, "{e:?}");
        let m = DMatrix::<f64>::identity(5, 5) * 2.0 - DMatrix::from_element(5, 5, 1.0);
        let mut e: Vec<f64> = jacobi_eigenvalues(&m).iter().cloned().collect();
        e.sort_by(f64::total_cmp);
        assert!(
            (e[0] + 3.0).abs() < 1e-13 && e[1..].iter().all(|v| (v - 2.0).abs() < 1e-13),
            "{e:?}"
        );
    }

    #[test]
    fn the_jacobi_svd_reconstructs_and_matches_nalgebra() {
        let mut rng = crate::rng::SplitMix64::new(7);
        for (r, c) in [(30, 6), (6, 30), (5, 5)] {
            let a = DMatrix::from_fn(r, c, |_, _| rng.uniform(-1.0, 1.0));
            let j = jacobi_svd(a.clone());
            let (u, vt) = (j.u.clone().unwrap(), j.v_t.clone().unwrap());
            let back = &u * DMatrix::from_diagonal(&j.singular_values) * &vt;
            assert!(
                (&back - &a).amax() < 1e-12,
                "{r}×{c}: reconstruction off by {}",
                (&back - &a).amax()
            );
            let want = a.singular_values();
            assert!((&j.singular_values - &want).amax() < 1e-12, "{r}×{c}");
            // The least-squares solve through it is nalgebra's.
            let b = DMatrix::from_fn(r, 1, |i, _| i as f64);
            let (x1, x2) = (
                j.solve(&b, 1e-12).unwrap(),
                a.clone().svd(true, true).solve(&b, 1e-12).unwrap(),
            );
            assert!((x1 - x2).amax() < 1e-10, "{r}×{c}");
        }
    }
}
