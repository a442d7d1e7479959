//! Small dense linear-algebra helpers on top of nalgebra.

use nalgebra::DMatrix;

/// Largest real part of the eigenvalues of a square matrix.
pub fn spectral_abscissa(a: &DMatrix<f64>) -> f64 {
    if a.nrows() == 0 {
        return f64::NEG_INFINITY;
    }
    if !a.iter().all(|v| v.is_finite()) {
        // nalgebra's Schur iteration does not terminate on non-finite input.
        return f64::NAN;
    }
    a.complex_eigenvalues()
        .iter()
        .map(|z| z.re)
        .fold(f64::NEG_INFINITY, f64::max)
}

/// All eigenvalues in the open left half plane (false for a non-finite matrix).
pub fn is_hurwitz(a: &DMatrix<f64>) -> bool {
    spectral_abscissa(a) < 0.0
}

/// Symmetric and positive definite (Cholesky succeeds).
pub fn is_spd(a: &DMatrix<f64>) -> bool {
    a.is_square()
        && a.iter().all(|v| v.is_finite())
        && (a - a.transpose()).amax() <= 1e-12 * (1.0 + a.amax())
        && a.clone().cholesky().is_some()
}

/// Solve the continuous Lyapunov equation Aᵀ P + P A + Q = 0 by the Kronecker form
/// (fine for the state sizes kairos handles, n ≤ 8). Returns None if singular.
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
/// entry (nalgebra's SVD does not terminate on one).
pub fn norm2(a: &DMatrix<f64>) -> f64 {
    if a.is_empty() {
        return 0.0;
    }
    if !a.iter().all(|v| v.is_finite()) {
        return f64::INFINITY;
    }
    a.singular_values().iter().cloned().fold(0.0, f64::max)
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
